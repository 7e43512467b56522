//! One monitored training rollout (paper sec. 3.3.1-3.3.2): the current policy drives
//! the twin through the control loop in lockstep; the [`monitor`](crate::monitor) looks
//! at 5 Hz and proposes continue / recover / complete to the loop's gates; an accepted
//! recovery pauses the simulation for [`recovery`](crate::recovery) planning, runs the
//! correction on the recovery port and hands back to the policy, whose observations are
//! refreshed at once. Recovery requests, executed corrections and the final outcome are
//! separate events. Nothing is rendered during the rollout: with `keep_replay` the
//! episode can be replayed bit for bit ([`replay`]) and rendered into a dataset, which
//! the caller does only for the successes it keeps (corrected ones included); every
//! record goes to attribution.

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use control::{
    ClientPorts, ControlInput, Event, GateVerdict, LockstepSession, LoopChannels, LoopConfig, POLICY_RATE_HZ, Robot,
    RunMode, Source, TickRecord,
};
use motion::demo::DemoGenerator;
use record::{DataSource, EpisodeEvent, EpisodeEventKind};
use sim_twin::render::{Camera, Renderer};

use crate::attribution::RolloutRecord;
use crate::eval::rollout::{ChunkSource, RolloutOptions};
use crate::monitor::judge::ExternalJudge;
use crate::monitor::{Failure, MonitorSettings, ProgrammaticMonitor, Watched};
use crate::recovery::{ActiveCorrection, CorrectionMode};

/// How a monitored rollout runs.
#[derive(Clone, Debug)]
pub struct MonitoredOptions {
    /// Time limit, policy image size, re-planning interval.
    pub rollout: RolloutOptions,
    /// The programmatic checks.
    pub monitor: MonitorSettings,
    /// What a correction provides.
    pub correction: CorrectionMode,
    /// Whether the arm that would hold during a correction stands aside first when it
    /// touches the source or blocks every plan (`DemoGenerator::plan_correction`).
    pub stand_aside: bool,
    /// The loop's run mode: `SimCollection` lets the gates accept recoveries;
    /// `Evaluation` forbids them (the monitor still proposes, the gates refuse).
    pub mode: RunMode,
    /// Keep what a bit-identical replay needs ([`Replay`]).
    pub keep_replay: bool,
    /// A live view that shows one rollout at a time in real time (`rsi --live`).
    pub watch: Option<std::sync::Arc<crate::eval::watch::Watch>>,
}

impl Default for MonitoredOptions {
    fn default() -> Self {
        MonitoredOptions {
            rollout: RolloutOptions::default(),
            monitor: MonitorSettings::default(),
            correction: CorrectionMode::default(),
            stand_aside: false,
            mode: RunMode::SimCollection,
            keep_replay: false,
            watch: None,
        }
    }
}

/// Enough to replay an episode bit for bit without the policy, the monitor or the
/// planner: the joint targets in force at every physics step, and the loop's record of
/// the first tick of every 50 Hz step (what a dataset frame stores besides the images).
#[derive(Clone, Debug)]
pub struct Replay {
    /// Targets per physics step (the twin's command log).
    pub commands: Vec<control::JointVector>,
    /// One tick record per 50 Hz step.
    pub records: Vec<control::TickRecord>,
    /// Ticks per 50 Hz step.
    pub ticks_per_step: usize,
    /// The twin's state hash at the end.
    pub final_hash: u64,
}

/// Replays `replay` on `twin` (freshly reset with the episode's seed), calling `frame`
/// after the first tick of every 50 Hz step with that step's record, as the rollout's
/// recorder saw them. Checks on the way that every step starts from the joint state the
/// rollout recorded (a record holds the state read at the start of its tick) and that
/// the end state is the rollout's; errors at the first difference.
pub fn replay(
    twin: &mut sim_twin::Twin,
    replay: &Replay,
    period_ns: u64,
    frame: &mut dyn FnMut(&sim_twin::Twin, &control::TickRecord) -> Result<()>,
) -> Result<()> {
    twin.enable().map_err(|e| anyhow::anyhow!("{e}"))?;
    for (i, target) in replay.commands.iter().enumerate() {
        let record = (i % replay.ticks_per_step == 0).then(|| replay.records.get(i / replay.ticks_per_step)).flatten();
        if let Some(r) = record
            && twin.measured_state().position != r.state.position
        {
            anyhow::bail!("the replay diverged from the rollout at step {}", i / replay.ticks_per_step);
        }
        twin.write_command(&control::JointCommand::position(*target)).map_err(|e| anyhow::anyhow!("{e}"))?;
        twin.advance_time(period_ns);
        if let Some(r) = record {
            frame(twin, r)?;
        }
    }
    if twin.state_hash() != replay.final_hash {
        anyhow::bail!("the replay diverged from the rollout (end state {:016x})", twin.state_hash());
    }
    Ok(())
}

/// What a monitored rollout came to.
#[derive(Clone, Debug)]
pub struct MonitoredEpisode {
    /// The stored record (without attribution: that comes after the round).
    pub record: RolloutRecord,
    /// Requests, corrections, gate verdicts and the outcome, in time order.
    pub events: Vec<EpisodeEvent>,
    /// `rollout`, or `rollout_with_correction` once a correction ran.
    pub data_source: DataSource,
    /// Ticks commanded by the recovery port.
    pub recovery_ticks: u64,
    /// What a replay needs (with [`MonitoredOptions::keep_replay`]).
    pub replay: Option<Replay>,
}

/// Tilt of the source from how it stood at the start beyond which a failed correction's
/// record says it toppled, deg. The stored grasps, re-grounded to a toppled object (eq.
/// recovery_grasp), turn with it and mostly leave the arm's reach; a round part lying on
/// its side has grasps of its own ([`motion::grasps::lies_on_side`]), and the note says
/// what the failure faced when those fail too.
pub const TOPPLED_DEG: f64 = 45.0;

/// "the NAME has toppled: N deg from how it stood" when the object's axis `up` (world)
/// has turned more than [`TOPPLED_DEG`] from `up_at_start`.
pub fn toppled(name: &str, up_at_start: &nalgebra::Vector3<f64>, up: &nalgebra::Vector3<f64>) -> Option<String> {
    let tilt = crate::monitor::tilt_deg(up_at_start, up);
    (tilt > TOPPLED_DEG).then(|| format!("the {name} has toppled: {tilt:.0} deg from how it stood"))
}

/// The state of one monitored rollout between 50 Hz steps: the monitor, the running
/// correction and everything the episode's record will say.
struct Rollout<'a> {
    generator: &'a DemoGenerator,
    options: &'a MonitoredOptions,
    /// Task index in the generator, and what seeds its corrections (`seed ^ number`).
    index: usize,
    correction_seed: u64,
    compiled: motion::tasks::CompiledTask,
    task: sim_twin::scene::TaskSpec,
    watched: Watched,
    monitor: ProgrammaticMonitor,
    ensemble: Option<crate::eval::ensemble::TemporalEnsemble>,
    period_ns: u64,
    /// When the episode started on the twin's clock (for the loop's event stamps).
    start_ns: u64,
    measured: control::JointVector,
    command: control::JointVector,
    events: Vec<EpisodeEvent>,
    next_request: u64,
    /// The correction and its step, counted from the accepted gate.
    correction: Option<(ActiveCorrection, usize)>,
    requested: u32,
    executed: u32,
    recovery_ticks: u64,
    last_failure: Option<Failure>,
    correction_failures: Vec<String>,
    ever_held: bool,
    completed_by_gate: bool,
    episode_ticks: u64,
    step_records: Vec<control::TickRecord>,
}

impl Rollout<'_> {
    fn push(&mut self, kind: EpisodeEventKind, reason: String, tick: u64) {
        self.events.push(EpisodeEvent { time_s: tick as f64 * self.period_ns as f64 * 1e-9, kind, reason });
    }

    /// A running correction advances one step; when it ends, control goes back to the
    /// policy, whose observation is refreshed in this same step.
    fn advance_correction(&mut self, twin: &sim_twin::Twin, client: &mut ClientPorts<'_>, step: u64) {
        let Some((mut c, mut r)) = self.correction.take() else { return };
        r += 1;
        let mut replan_failed = false;
        if c.replan_due(r) {
            // The arm is out of the way and what it touched has settled: the rest is
            // planned from the scene as it is now (the simulation pauses again).
            let tick = self.episode_ticks.saturating_sub(1);
            match self.generator.plan_correction(twin, self.index, self.correction_seed, self.options.stand_aside) {
                Ok((program, probed)) => {
                    c.continue_with(r, &program, self.options.correction, probed);
                    let why = format!("correction planned again once out of the way ({probed} candidate(s) probed)");
                    self.push(EpisodeEventKind::Correction, why, tick);
                }
                Err(rejection) => {
                    let failure = format!("once out of the way: {rejection}");
                    let why = format!("no correction could be planned: {failure}");
                    self.correction_failures.push(failure);
                    self.push(EpisodeEventKind::RecoveryRequest, why, tick);
                    replan_failed = true;
                }
            }
        }
        if replan_failed || c.finished(r) {
            let input = if replan_failed { ControlInput::RecoveryFailed } else { ControlInput::RecoveryDone };
            let _ = client.inputs.enqueue(input);
            self.monitor.restart_clocks();
            self.next_request = step;
            if let Some(e) = self.ensemble.as_mut() {
                e.clear();
            }
        } else {
            if let Some(chunk) = c.chunk_at(r) {
                let _ = client.recovery_chunks.enqueue(chunk);
            }
            self.correction = Some((c, r));
        }
    }

    /// Asks the policy when its chunk is spent (never during a correction).
    fn ask_policy(
        &mut self,
        twin: &sim_twin::Twin,
        cameras: (&Renderer, &[Camera]),
        policy: &mut dyn ChunkSource,
        client: &mut ClientPorts<'_>,
        step: u64,
    ) -> Result<()> {
        if self.correction.is_some() || step < self.next_request {
            return Ok(());
        }
        let rollout = &self.options.rollout;
        let (renderer, cams) = cameras;
        let reply = crate::eval::rollout::ask(
            policy,
            twin,
            renderer,
            cams,
            &self.measured,
            &self.task.instruction,
            step,
            rollout,
        )?;
        let reply = match self.ensemble.as_mut() {
            Some(e) => e.combine(reply),
            None => reply,
        };
        let _ = client.policy_chunks.enqueue(reply.to_chunk()?);
        self.next_request = step + rollout.steps_to_execute(reply.actions.len());
        Ok(())
    }

    /// The monitor looks at 5 Hz, from the state at the start of the step, and proposes
    /// to the loop's gates.
    fn watch(
        &mut self,
        twin: &sim_twin::Twin,
        (renderer, cams): (&Renderer, &[Camera]),
        client: &mut ClientPorts<'_>,
        judge: Option<&mut ExternalJudge>,
        step: u64,
    ) -> Result<()> {
        if !step.is_multiple_of(10) || step == 0 {
            return Ok(());
        }
        let time_s = step as f64 / POLICY_RATE_HZ;
        let snap = self.watched.snapshot(twin, &self.command, time_s);
        let mut d = self.monitor.observe(snap, twin.time_ns());
        if let Some(j) = judge {
            // The judge sees what the cameras see now, with the looks before it.
            let frames = cams
                .iter()
                .map(|c| Ok((c.name.as_str().to_string(), crate::cameras::render(twin, renderer, c)?)))
                .collect::<Result<Vec<_>>>()?;
            j.see(time_s, &frames)?;
            let request = serde_json::json!({
                "kind": "decide", "task": self.task.id, "instruction": self.task.instruction,
                "time_s": time_s, "programmatic": d,
            });
            d = j.decide(&request, &d)?;
        }
        self.ever_held |= d.ever_held;
        if d.failure.is_some() {
            self.last_failure = d.failure;
        }
        if d.decision.kind != control::DecisionKind::Continue {
            let _ = client.decisions.enqueue(d.decision);
            // The loop logs the request and its verdict; this is the monitor's why.
            self.push(EpisodeEventKind::Gate, format!("monitor: {}", d.reason), self.episode_ticks);
        }
        Ok(())
    }

    /// After every tick: the record's figures, and the loop's events (an accepted
    /// recovery is planned here, the simulation paused). False once the gates
    /// completed the episode.
    fn after_tick(
        &mut self,
        twin: &sim_twin::Twin,
        record: &TickRecord,
        client: &mut ClientPorts<'_>,
        first: bool,
    ) -> bool {
        self.episode_ticks += 1;
        self.measured = record.state.position;
        self.command = record.command.position;
        if record.source == Source::Recovery {
            self.recovery_ticks += 1;
        }
        if first && self.options.keep_replay {
            self.step_records.push(*record);
        }
        while client.records.dequeue().is_some() {}
        while let Some(e) = client.events.dequeue() {
            if let Some(ev) = EpisodeEvent::from_loop(&e, self.start_ns) {
                self.events.push(ev);
            }
            match e.event {
                Event::Gate { verdict: GateVerdict::RecoverAccepted, .. } => self.start_correction(twin, client),
                Event::EpisodeComplete => self.completed_by_gate = true,
                _ => {}
            }
        }
        !self.completed_by_gate
    }

    /// Plans a correction for an accepted recovery from the twin as it is (only read:
    /// probing cannot advance it) and sends its first chunk, or tells the loop it failed.
    fn start_correction(&mut self, twin: &sim_twin::Twin, client: &mut ClientPorts<'_>) {
        let tick = self.episode_ticks - 1;
        self.requested += 1;
        match self.generator.plan_correction(twin, self.index, self.correction_seed, self.options.stand_aside) {
            Ok((program, probed)) => {
                let c = ActiveCorrection::new(&program, self.options.correction, probed);
                if let Some(chunk) = c.chunk_at(0) {
                    let _ = client.recovery_chunks.enqueue(chunk);
                }
                let why = format!(
                    "correction planned ({} steps, {probed} candidate(s) probed, {:?})",
                    c.len(),
                    self.options.correction
                );
                self.push(EpisodeEventKind::Correction, why, tick);
                self.executed += 1;
                self.correction = Some((c, 0));
            }
            Err(rejection) => {
                let _ = client.inputs.enqueue(ControlInput::RecoveryFailed);
                let mut failure = rejection.to_string();
                let source = self.compiled.source;
                let up = twin.object_pose(source).rotation * nalgebra::Vector3::z();
                let name = &twin.scene().spec.objects[source].name;
                if let Some(note) = toppled(name, &self.watched.source_up, &up) {
                    failure += &format!(" ({note})");
                }
                let why = format!("no correction could be planned: {failure}");
                self.correction_failures.push(failure);
                self.push(EpisodeEventKind::RecoveryRequest, why, tick);
            }
        }
    }
}

/// Runs rollout `number` of task `index` from the p_0 reset drawn with `seed`.
#[allow(clippy::too_many_arguments)] // each is one independent input of the episode
pub fn run_monitored(
    generator: &DemoGenerator,
    index: usize,
    seed: u64,
    number: u64,
    policy: &mut dyn ChunkSource,
    options: &MonitoredOptions,
    mut judge: Option<&mut ExternalJudge>,
) -> Result<MonitoredEpisode> {
    let compiled = generator.tasks()[index].clone();
    let mut twin = generator.twin(seed, &BTreeMap::new())?;
    let task = twin
        .scene()
        .spec
        .tasks
        .iter()
        .find(|t| t.id == compiled.id)
        .cloned()
        .context("the compiled task is not in the scene")?;
    let groups = |object: usize| {
        let name = &twin.scene().spec.objects[object].name;
        twin.scene().spec.reset_groups.iter().find(|g| g.members.contains(name)).map(|g| g.name.clone())
    };
    let (source_group, target_group) = (groups(compiled.source), groups(compiled.target));
    let reset = twin.reset_sample().offsets();
    let watched = Watched::new(&twin, &task, &compiled);
    if options.keep_replay {
        twin.log_commands();
    }
    let config = LoopConfig { mode: options.mode, ..LoopConfig::default() };
    let settings = config.validate().context("loop configuration")?;
    let mut channels = Box::new(LoopChannels::new());
    let start_ns = twin.time_ns();
    let (mut session, initial) =
        LockstepSession::start(&mut twin, settings, &mut channels).map_err(|e| anyhow::anyhow!("{e}"))?;
    let renderer = Renderer::new(&twin);
    let cams = Camera::default_rig(options.rollout.image_size, options.rollout.image_size);
    if let Some(j) = judge.as_deref_mut() {
        j.clear_window();
    }
    session.start_policy();
    let mut run = Rollout {
        generator,
        options,
        index,
        correction_seed: seed ^ number,
        compiled,
        task,
        watched,
        monitor: ProgrammaticMonitor::new(options.monitor.clone()),
        ensemble: options.rollout.temporal_ensemble.map(crate::eval::ensemble::TemporalEnsemble::new).transpose()?,
        period_ns: session.settings().period_ns,
        start_ns,
        measured: initial.position,
        command: initial.position,
        events: Vec::new(),
        next_request: 0,
        correction: None,
        requested: 0,
        executed: 0,
        recovery_ticks: 0,
        last_failure: None,
        correction_failures: Vec::new(),
        ever_held: false,
        completed_by_gate: false,
        episode_ticks: 0,
        step_records: Vec::new(),
    };
    let steps = (options.rollout.max_seconds * POLICY_RATE_HZ).ceil() as u64;
    let mut view = options.watch.as_deref().and_then(|w| w.claim(format!("{} rollout {number}", run.compiled.id)));
    for step in 0..steps {
        run.advance_correction(&twin, &mut session.client, step);
        run.ask_policy(&twin, (&renderer, &cams), policy, &mut session.client, step)?;
        run.watch(&twin, (&renderer, &cams), &mut session.client, judge.as_deref_mut(), step)?;
        let mut first = true;
        let going = session.step(&mut twin, |twin, record, client| {
            let going = run.after_tick(twin, record, client, first);
            first = false;
            Ok::<_, std::convert::Infallible>(going)
        })?;
        if let Some(v) = view.as_mut() {
            v.observe(step, &twin, if run.correction.is_some() { "recovery" } else { "policy" });
        }
        if !going {
            break;
        }
    }
    drop(view);
    let ticks_per_step = session.ticks_per_step();
    let replay = options.keep_replay.then(|| Replay {
        commands: twin.take_command_log(),
        records: std::mem::take(&mut run.step_records),
        ticks_per_step: ticks_per_step as usize,
        final_hash: twin.state_hash(),
    });
    if let Some(r) = &replay
        && r.commands.len() as u64 != run.episode_ticks
    {
        let ticks = run.episode_ticks;
        anyhow::bail!("{} physics steps for {ticks} ticks: the replay needs one per tick", r.commands.len());
    }
    Ok(run.finish(&twin, number, seed, (reset, source_group, target_group), replay))
}

impl Rollout<'_> {
    /// The episode's record once the loop has stopped: the success predicate's verdict
    /// is the outcome.
    fn finish(
        mut self,
        twin: &sim_twin::Twin,
        number: u64,
        seed: u64,
        (reset, source_group, target_group): (BTreeMap<String, [f64; 3]>, Option<String>, Option<String>),
        replay: Option<Replay>,
    ) -> MonitoredEpisode {
        let final_check = sim_twin::success::check(twin, &self.task);
        let success = final_check.success;
        let outcome = if success { "success".to_string() } else { format!("failure: {}", final_check.reason) };
        self.push(EpisodeEventKind::Outcome, outcome, self.episode_ticks);
        let data_source = if self.executed > 0 { DataSource::RolloutWithCorrection } else { DataSource::Rollout };
        MonitoredEpisode {
            record: RolloutRecord {
                task: self.compiled.id.clone(),
                number,
                seed,
                reset,
                source_group,
                target_group,
                completed: true,
                success,
                recoveries_requested: self.requested,
                corrections_executed: self.executed,
                correction_failures: self.correction_failures,
                failure: if success { None } else { self.last_failure },
                ever_held: self.ever_held,
                seconds: self.episode_ticks as f64 * self.period_ns as f64 * 1e-9,
                episode_index: None,
                attribution: None,
            },
            events: self.events,
            data_source,
            recovery_ticks: self.recovery_ticks,
            replay,
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{UnitQuaternion, Vector3};

    use super::toppled;

    #[test]
    fn a_failed_correction_says_when_the_object_toppled() {
        let up = Vector3::z();
        let tilted = |deg: f64| UnitQuaternion::from_euler_angles(deg.to_radians(), 0.0, 0.0) * up;
        assert_eq!(toppled("soda_bottle", &up, &tilted(30.0)), None);
        assert_eq!(
            toppled("soda_bottle", &up, &tilted(90.0)).as_deref(),
            Some("the soda_bottle has toppled: 90 deg from how it stood")
        );
        // Spinning about its own axis is not toppling.
        let spun = UnitQuaternion::from_euler_angles(0.0, 0.0, 2.0) * up;
        assert_eq!(toppled("soda_bottle", &up, &spun), None);
    }
}
