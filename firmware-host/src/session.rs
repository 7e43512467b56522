//! A control session on the station: the loop, paced, driving a [`Robot`] from a
//! waypoint script, with the events and figures a technician reads afterwards.
//!
//! Chunks come from an out-of-process policy through the bridge ([`PolicySource`]:
//! requested early enough on a worker thread), or, without one, from waypoints in the
//! config, fed to the loop as 50 Hz action chunks exactly as a policy's would be.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::operator::{EpisodeMark, EvaluationLog, OperatorCommand};
use control::{
    ActionChunk, ClientPorts, ControlInput, ControlLoop, Event, FaultSet, JointVector, Pacer, Robot, Source, StopCause,
    TickRecord,
};
use serde::{Deserialize, Serialize};

/// One waypoint: where the 14 joints should be at a time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Time after the start, s.
    pub at_s: f64,
    /// Joint positions (rad; grippers 0 = closed .. 1 = open), ALOHA order.
    pub position: [f64; 14],
}

/// Waypoints reached with smoothstep blends; the start is wherever the arms are.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaypointScript {
    /// In time order.
    pub waypoints: Vec<Waypoint>,
}

impl WaypointScript {
    /// Checks times are finite, non-negative and increasing, positions finite.
    pub fn validate(&self) -> Result<(), String> {
        let mut last = 0.0;
        for (i, w) in self.waypoints.iter().enumerate() {
            if !w.at_s.is_finite() || w.at_s < last || (i > 0 && w.at_s == last) {
                return Err(format!("motion.waypoints[{i}].at_s = {}: times must increase from 0", w.at_s));
            }
            if w.position.iter().any(|x| !x.is_finite()) {
                return Err(format!("motion.waypoints[{i}].position holds a non-finite value"));
            }
            last = w.at_s;
        }
        Ok(())
    }

    /// The target at `t_s` from `start` (held after the last waypoint).
    pub fn target_at(&self, t_s: f64, start: &JointVector) -> JointVector {
        let (mut from, mut t0) = (*start, 0.0);
        for w in &self.waypoints {
            let to = JointVector(w.position);
            if t_s < w.at_s {
                let a = ((t_s - t0) / (w.at_s - t0)).clamp(0.0, 1.0);
                return from.lerp(&to, a * a * (3.0 - 2.0 * a));
            }
            (from, t0) = (to, w.at_s);
        }
        from
    }

    /// A 50-step chunk (policy steps of `step_s`) starting at `start_step`.
    pub fn chunk(&self, start_step: u64, step_s: f64, start: &JointVector) -> ActionChunk {
        let targets: [JointVector; 50] =
            std::array::from_fn(|i| self.target_at((start_step + i as u64) as f64 * step_s, start));
        ActionChunk::from_slice(start_step, &targets).unwrap_or_else(|_| unreachable!("50 targets fit a chunk"))
    }

    /// The last waypoint's position.
    pub fn goal(&self) -> Option<JointVector> {
        self.waypoints.last().map(|w| JointVector(w.position))
    }
}

/// Operator commands the report lists; later ones are applied, not listed.
pub const MAX_LOGGED_COMMANDS: usize = 1000;
/// Loop events the report lists.
pub const MAX_LISTED_EVENTS: usize = 10_000;

/// An operator command as the session's worker applied it.
#[derive(Clone, Debug, Serialize)]
pub struct AppliedCommand {
    /// The latest tick record the worker had seen.
    pub tick: u64,
    /// The command (`Debug` spelling).
    pub command: String,
}

/// What a session did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SessionReport {
    /// Ticks run.
    pub ticks: u64,
    /// Loop time covered, s.
    pub seconds: f64,
    /// Largest joint error to the last waypoint at the end, rad (gripper: opening).
    pub final_error: f64,
    /// Final measured joint positions.
    pub final_position: Vec<f64>,
    /// Faults the robot reported (union).
    pub faults_seen: String,
    /// Faults as bits.
    pub fault_bits: u32,
    /// Tick of the first fault event, if any.
    pub first_fault_tick: Option<u64>,
    /// Source at the end.
    pub final_source: String,
    /// Why the loop stopped, if it did.
    pub stop_cause: Option<String>,
    /// Ticks the limiter changed the command.
    pub limited_ticks: u64,
    /// Largest change of a commanded joint between two consecutive ticks, rad.
    pub max_command_step: f64,
    /// The same per joint (ALOHA order), rad: each against its own velocity limit.
    pub max_joint_steps: Vec<f64>,
    /// Ticks that started late (wall clock).
    pub late_ticks: u64,
    /// The loop's events, as JSON lines (the first [`MAX_LISTED_EVENTS`]).
    pub events: Vec<String>,
    /// Events beyond those listed.
    pub events_not_listed: u64,
    /// The out-of-process policy's counters, when one drove the arms.
    pub policy: Option<policy_bridge::runner::RequesterStats>,
    /// State messages published on LCM.
    pub lcm_published: Option<u64>,
    /// Operator messages on LCM the station acted on.
    pub lcm_accepted: Option<u64>,
    /// Operator messages on LCM it refused, by reason (never acted on).
    pub lcm_refused: Option<std::collections::BTreeMap<crate::lcm::auth::Rejected, u64>>,
    /// Ticks the operator commanded (`intervention`).
    pub intervention_ticks: u64,
    /// Episode marks the operator sent (success / failure / re-record).
    pub operator_marks: Vec<String>,
    /// Operator commands (LCM, keyboard) as applied, each with the latest tick the worker
    /// had seen: the loop applies it at its next tick. At most [`MAX_LOGGED_COMMANDS`].
    pub operator_commands: Vec<AppliedCommand>,
    /// HIL episodes committed to the dataset.
    pub episodes_recorded: Option<u64>,
    /// Episodes the operator dropped (re-record).
    pub episodes_dropped: u64,
    /// Why recording stopped, if it did.
    pub recording_error: Option<String>,
    /// The evaluation report, in an evaluation run.
    pub evaluation: Option<record::evaluation::EvaluationReport>,
}

/// Leader arms read off the followers' buses (by the loop thread, handed over through a
/// bounded queue): their pose drives the arms while the operator has taken over, and
/// moving a leader more than `takeover_rad` from where it rested takes over. With
/// `align_rad` set (`handover = "wait_for_alignment"`), a takeover waits until every
/// leader joint is within that of the follower's.
pub struct LeaderFeed<'q> {
    /// Leader poses from the loop thread.
    pub poses: heapless::spsc::Consumer<'q, JointVector>,
    /// Takeover when a leader joint moves this far from its resting pose, rad (0: off).
    pub takeover_rad: f64,
    /// Wait for alignment within this, rad (`None`: ramp at once).
    pub align_rad: Option<f64>,
    latest: Option<JointVector>,
    rest: Option<JointVector>,
    pending: bool,
    announced: bool,
}

impl<'q> LeaderFeed<'q> {
    /// A feed from `poses`.
    pub fn new(poses: heapless::spsc::Consumer<'q, JointVector>, takeover_rad: f64) -> LeaderFeed<'q> {
        LeaderFeed { poses, takeover_rad, align_rad: None, latest: None, rest: None, pending: false, announced: false }
    }

    /// Asks for a takeover: at once, or once aligned.
    fn request_takeover(&mut self, client: &mut ClientPorts<'_>) {
        if self.align_rad.is_some() {
            self.pending = true;
        } else {
            let _ = client.inputs.enqueue(ControlInput::OperatorTakeover);
        }
    }

    fn on_tick(&mut self, r: &TickRecord, client: &mut ClientPorts<'_>) {
        while let Some(p) = self.poses.dequeue() {
            self.latest = Some(p);
        }
        let Some(pose) = self.latest else { return };
        if r.source == Source::Operator {
            let _ = client.operator.enqueue(control::OperatorTarget { time_ns: r.time_ns, position: pose });
            self.rest = None;
            self.pending = false;
            return;
        }
        let arm_joints = || (0..14).filter(|j| j % 7 != 6);
        if self.pending
            && let Some(align) = self.align_rad
        {
            let apart = arm_joints().map(|j| (pose[j] - r.state.position[j]).abs()).fold(0.0, f64::max);
            if apart <= align {
                let _ = client.inputs.enqueue(ControlInput::OperatorTakeover);
                self.pending = false;
                self.announced = false;
            } else if !self.announced {
                eprintln!(
                    "takeover: waiting for the leader arms to come within {align} rad of the followers ({apart:.2} rad apart)"
                );
                self.announced = true;
            }
            return;
        }
        let rest = *self.rest.get_or_insert(pose);
        let moved = arm_joints().map(|j| (pose[j] - rest[j]).abs()).fold(0.0, f64::max);
        if self.takeover_rad > 0.0 && moved > self.takeover_rad {
            self.request_takeover(client);
        }
    }
}

/// What besides the loop a session runs, all on its worker thread.
#[derive(Default)]
pub struct Peripherals<'q> {
    /// An out-of-process policy.
    pub policy: Option<PolicySource>,
    /// LCM: state out, operator commands and events in.
    pub lcm: Option<crate::lcm::station::LcmStation>,
    /// HIL (or evaluation) episodes into a dataset.
    pub recorder: Option<crate::hil_recording::HilRecorder>,
    /// Leader arms.
    pub leader: Option<LeaderFeed<'q>>,
    /// Keyboard / foot-pedal commands.
    pub keyboard: Option<std::sync::mpsc::Receiver<OperatorCommand>>,
    /// An evaluation run's trials.
    pub evaluation: Option<EvaluationLog>,
}

/// Applies one operator command (from LCM or the keyboard) on the worker thread.
fn apply_command(
    command: OperatorCommand,
    (now_ns, source): (u64, Source),
    client: &mut ClientPorts<'_>,
    p: &mut Peripherals<'_>,
    report: &mut SessionReport,
) {
    let operator_has_it = source == Source::Operator || p.leader.as_ref().is_some_and(|l| l.pending);
    let command = match command {
        OperatorCommand::Toggle if operator_has_it => OperatorCommand::Release,
        OperatorCommand::Toggle => OperatorCommand::Takeover,
        c => c,
    };
    match command {
        OperatorCommand::Takeover => match p.leader.as_mut() {
            Some(l) if p.evaluation.is_none() => l.request_takeover(client),
            // In evaluation the loop refuses it (and says so in its events).
            _ => {
                let _ = client.inputs.enqueue(ControlInput::OperatorTakeover);
            }
        },
        OperatorCommand::Release => {
            if let Some(l) = p.leader.as_mut() {
                l.pending = false;
            }
            let _ = client.inputs.enqueue(ControlInput::OperatorRelease);
        }
        OperatorCommand::EStop => {
            let _ = client.inputs.enqueue(ControlInput::EStop);
        }
        OperatorCommand::Rearm => {
            let _ = client.inputs.enqueue(ControlInput::Rearm);
        }
        OperatorCommand::Next => {
            if let Some(e) = p.evaluation.as_mut() {
                if !e.start(now_ns) {
                    report.operator_marks.push("next: a trial is already running".into());
                    return;
                }
                // What was recorded while the operator reset the scene is no trial.
                if let Some(rec) = p.recorder.as_mut() {
                    rec.discard();
                }
            }
            let _ = client.inputs.enqueue(ControlInput::StartPolicy);
            report.operator_marks.push("next".into());
        }
        OperatorCommand::Toggle => unreachable!("resolved above"),
        OperatorCommand::Mark(mark, detail) => {
            let name = match mark {
                EpisodeMark::Success => "success",
                EpisodeMark::Failure => "failure",
                EpisodeMark::ReRecord => "re-record",
            };
            let text = format!("{name} {detail}").trim().to_string();
            if let Some(rec) = p.recorder.as_mut() {
                match mark {
                    EpisodeMark::Success => rec.end_episode(Some(Some(true)), &text),
                    EpisodeMark::Failure => rec.end_episode(Some(Some(false)), &text),
                    EpisodeMark::ReRecord => rec.end_episode(None, &text),
                }
            }
            if let Some(e) = p.evaluation.as_mut() {
                if !e.mark(mark, &detail, now_ns) {
                    report.operator_marks.push(format!("{text}: no trial is running (send next first)"));
                    return;
                }
                // The trial is over: hold until the operator has reset the scene.
                let _ = client.inputs.enqueue(ControlInput::EndEpisode);
            }
            report.operator_marks.push(text);
        }
    }
}

/// An out-of-process policy as the chunk source: observations (joint state; this
/// process has no cameras yet, so no images) go out when the requester wants one.
pub struct PolicySource {
    /// Requests chunks on its own thread.
    pub requester: policy_bridge::runner::ChunkRequester,
    /// The instruction sent with each observation.
    pub prompt: String,
}

impl PolicySource {
    fn feed(&mut self, r: &TickRecord, client: &mut ClientPorts<'_>) {
        if r.source == Source::Policy && self.requester.wants_observation(r.policy_step) {
            self.requester.send(policy_bridge::Observation {
                state: r.state.position.0.map(|x| x as f32),
                images: Vec::new(),
                prompt: self.prompt.clone(),
                advantage: None,
                episode: 0,
                step: r.policy_step,
                timestamp_ns: r.time_ns,
            });
        }
        if let Some(Ok(chunk)) = self.requester.poll(r.policy_step) {
            let _ = client.policy_chunks.enqueue(chunk);
        }
    }
}

/// Where a session runs.
pub struct SessionParts<'a, 'q, R, P> {
    /// The loop.
    pub cl: &'a mut ControlLoop<'q>,
    /// Its client ports.
    pub client: &'a mut ClientPorts<'q>,
    /// The robot.
    pub robot: &'a mut R,
    /// The pacer.
    pub pacer: &'a mut P,
}

/// Joint speed below which the arms count as at rest, rad/s.
pub const REST_SPEED: f64 = 0.01;

/// The controlled stop at the end of a run: the loop ends the episode (Hold brakes every
/// joint to rest within its limits, whoever had the arms) and ticks until the arms are
/// at rest or `max_ticks` have passed. Returns whether they came to rest. Records and
/// events of these ticks are discarded.
pub fn brake_to_rest<R: Robot, P: Pacer>(parts: SessionParts<'_, '_, R, P>, max_ticks: u64) -> bool {
    let SessionParts { cl, client, robot, pacer } = parts;
    let _ = client.inputs.enqueue(ControlInput::EndEpisode);
    for _ in 0..max_ticks {
        let t = pacer.wait_next();
        let r = cl.tick(robot, &t);
        while client.records.dequeue().is_some() {}
        while client.events.dequeue().is_some() {}
        let braking = matches!(r.source, Source::Hold | Source::Stopped);
        if braking && r.state.velocity.0.iter().all(|v| v.abs() < REST_SPEED) {
            return true;
        }
    }
    false
}

/// What both session runners learn from the loop's records and events.
#[derive(Default)]
struct Tally {
    /// The previous record's tick and command (steps are taken only between
    /// consecutive ticks: a record the queue dropped would double one).
    previous: Option<(u64, JointVector)>,
    /// Every fault the robot reported.
    seen: FaultSet,
    /// The faults of the latest fault event (what the robot reports now, while the
    /// records carry the fault flag).
    current: FaultSet,
}

impl Tally {
    fn record(&mut self, report: &mut SessionReport, r: &TickRecord, period_ns: u64, goal: Option<JointVector>) {
        if r.flags.contains(control::TickFlags::LIMITED) {
            report.limited_ticks += 1;
        }
        if r.flags.contains(control::TickFlags::INTERVENTION) {
            report.intervention_ticks += 1;
        }
        if let Some((tick, p)) = self.previous
            && tick + 1 == r.tick
        {
            report.max_command_step = report.max_command_step.max(p.max_abs_diff(&r.command.position));
            report.max_joint_steps.resize(control::DOF, 0.0);
            for (j, step) in report.max_joint_steps.iter_mut().enumerate() {
                *step = step.max((r.command.position[j] - p[j]).abs());
            }
        }
        self.previous = Some((r.tick, r.command.position));
        report.ticks = r.tick + 1;
        report.seconds = (r.tick + 1) as f64 * period_ns as f64 * 1e-9;
        report.final_position = r.state.position.0.to_vec();
        report.final_source = format!("{:?}", r.source).to_lowercase();
        if let Some(goal) = goal {
            report.final_error = goal.max_abs_diff(&r.state.position);
        }
    }

    fn event(&mut self, report: &mut SessionReport, e: &control::TimedEvent) {
        if let Event::Fault { faults: f, .. } = e.event {
            self.seen = self.seen.union(f);
            self.current = f;
            report.first_fault_tick.get_or_insert(e.tick);
        }
        if let Event::SourceChanged { stop_cause: Some(c), .. } = e.event {
            report.stop_cause = Some(stop_cause_name(c).into());
        }
        // A long run's events are listed up to a bound, and counted beyond it (the MCAP
        // log keeps them all).
        if report.events.len() < MAX_LISTED_EVENTS {
            report.events.push(serde_json::to_string(e).unwrap_or_default());
        } else {
            report.events_not_listed += 1;
        }
    }

    /// Fault bits to publish with record `r`.
    fn faults_now(&self, r: &TickRecord) -> FaultSet {
        if r.flags.contains(control::TickFlags::FAULT) { self.current } else { FaultSet::NONE }
    }

    fn finish(&self, report: &mut SessionReport) {
        report.faults_seen = self.seen.to_string();
        report.fault_bits = self.seen.0;
    }
}

/// Runs the loop for `ticks` (or until `stop`), feeding `script` from `start` as
/// policy chunks every 0.5 s. `each` sees every tick (recording, checks).
pub fn run<R: Robot, P: Pacer>(
    parts: SessionParts<'_, '_, R, P>,
    script: &WaypointScript,
    start: JointVector,
    ticks: u64,
    stop: &AtomicBool,
    mut each: impl FnMut(&TickRecord, &mut R),
) -> SessionReport {
    let SessionParts { cl, client, robot, pacer } = parts;
    let mut report = SessionReport::default();
    let step_s = cl.settings().chunk_step_ns as f64 * 1e-9;
    if !script.waypoints.is_empty() {
        let _ = client.inputs.enqueue(ControlInput::StartPolicy);
    }
    let period = cl.settings().period_ns;
    let mut next_chunk_step = 0;
    let mut tally = Tally::default();
    for _ in 0..ticks {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let t = pacer.wait_next();
        if t.skipped > 0 {
            report.late_ticks += 1;
        }
        let r = cl.tick(robot, &t);
        if !script.waypoints.is_empty() && r.source == Source::Policy {
            let step = r.policy_step;
            if step >= next_chunk_step {
                let _ = client.policy_chunks.enqueue(script.chunk(step, step_s, &start));
                next_chunk_step = step + 25;
            }
        }
        tally.record(&mut report, &r, period, script.goal());
        while client.records.dequeue().is_some() {}
        while let Some(e) = client.events.dequeue() {
            tally.event(&mut report, &e);
        }
        each(&r, robot);
    }
    tally.finish(&mut report);
    report
}

fn stop_cause_name(c: StopCause) -> &'static str {
    match c {
        StopCause::EStop => "estop",
        StopCause::Fault => "fault",
        StopCause::Watchdog => "watchdog",
    }
}

/// The non-real-time side of a threaded session: operator input in, chunks out, every
/// record and event to the peripherals and the tally.
struct SessionWorker<'s, 'p, 'q> {
    script: &'s WaypointScript,
    peripherals: Peripherals<'p>,
    client: &'s mut ClientPorts<'q>,
    start: JointVector,
    step_s: f64,
    period_ns: u64,
    report: SessionReport,
    tally: Tally,
    next_chunk_step: u64,
    /// The latest tick's time and source: where operator commands apply.
    last: (u64, Source),
    /// The latest tick record's tick.
    last_tick: u64,
}

impl SessionWorker<'_, '_, '_> {
    /// Operator input from LCM and the keyboard: targets to the operator port,
    /// commands applied.
    fn operator_input(&mut self) {
        let p = &mut self.peripherals;
        let mut commands = Vec::new();
        if let Some(l) = p.lcm.as_mut() {
            while let Ok(m) = l.inputs.try_recv() {
                use crate::lcm::station::OperatorMsg;
                match m {
                    OperatorMsg::Target(position) => {
                        let target = control::OperatorTarget { time_ns: self.last.0, position };
                        let _ = self.client.operator.enqueue(target);
                    }
                    // The station admits only kinds `from_lcm` knows (and counts the rest).
                    OperatorMsg::Event(kind, detail) => commands.extend(OperatorCommand::from_lcm(kind, &detail)),
                }
            }
        }
        if let Some(k) = p.keyboard.as_ref() {
            commands.extend(k.try_iter());
        }
        for c in commands {
            if self.report.operator_commands.len() < MAX_LOGGED_COMMANDS {
                self.report.operator_commands.push(AppliedCommand { tick: self.last_tick, command: format!("{c:?}") });
            }
            apply_command(c, self.last, self.client, p, &mut self.report);
        }
    }

    /// One tick record: to the leader feed, LCM, the recorder and the tally; the next
    /// chunk when one is due.
    fn on_record(&mut self, r: &TickRecord) {
        self.last = (r.time_ns, r.source);
        self.last_tick = r.tick;
        let p = &mut self.peripherals;
        if let Some(l) = p.leader.as_mut() {
            l.on_tick(r, self.client);
        }
        if let Some(l) = p.lcm.as_mut() {
            l.on_tick(r, self.tally.faults_now(r));
        }
        if let Some(rec) = p.recorder.as_mut() {
            rec.on_tick(r);
        }
        if let Some(policy) = p.policy.as_mut() {
            policy.feed(r, self.client);
        } else if !self.script.waypoints.is_empty()
            && r.source == Source::Policy
            && r.policy_step + 5 >= self.next_chunk_step
        {
            let from = r.policy_step + 1;
            let _ = self.client.policy_chunks.enqueue(self.script.chunk(from, self.step_s, &self.start));
            self.next_chunk_step = from + 25;
        }
        self.tally.record(&mut self.report, r, self.period_ns, self.script.goal());
    }

    fn on_event(&mut self, e: &control::TimedEvent) {
        if let Some(rec) = self.peripherals.recorder.as_mut() {
            rec.on_event(e);
        }
        self.tally.event(&mut self.report, e);
    }

    /// The report once the loop has stopped and everything is drained: the
    /// peripherals' figures, and the recording's last episode committed (or, between
    /// evaluation trials, discarded).
    fn finish(mut self) -> SessionReport {
        self.tally.finish(&mut self.report);
        let mut report = self.report;
        let Peripherals { policy, lcm, recorder, evaluation, .. } = self.peripherals;
        let evaluation_running = evaluation.as_ref().is_some_and(|e| e.running());
        report.policy = policy.map(|p| p.requester.stats().clone());
        if let Some(l) = lcm {
            report.lcm_published = Some(l.published);
            report.lcm_accepted = Some(l.rejections.accepted.load(std::sync::atomic::Ordering::Relaxed));
            report.lcm_refused = Some(l.rejections.snapshot());
        }
        report.evaluation = evaluation.map(|e| e.report());
        if let Some(mut rec) = recorder {
            match report.evaluation.as_ref().map(|_| evaluation_running) {
                // Between evaluation trials: nothing to keep.
                Some(false) => rec.discard(),
                _ => rec.end_episode(Some(None), "end of the run"),
            }
            report.episodes_recorded = Some(rec.committed);
            report.episodes_dropped = rec.dropped;
            report.recording_error = rec.error;
        }
        report
    }
}

/// Runs the loop on this thread (call it after the real-time setup) and everything
/// else on a second one: feeding `script` as chunks, draining records and events,
/// `record` (MCAP). They share only the loop's bounded queues. `after_tick` runs on
/// the loop thread after every tick (the driver's event hand-off); it must not block.
#[allow(clippy::too_many_arguments)]
pub fn run_threaded<R: Robot, P: Pacer>(
    parts: SessionParts<'_, '_, R, P>,
    script: &WaypointScript,
    peripherals: Peripherals<'_>,
    start: JointVector,
    ticks: Option<u64>,
    stop: &AtomicBool,
    mut after_tick: impl FnMut(&mut R),
    mut record: impl FnMut(Option<&TickRecord>, Option<&control::TimedEvent>) + Send,
) -> SessionReport {
    let SessionParts { cl, client, robot, pacer } = parts;
    let loop_done = AtomicBool::new(false);
    let mut late_ticks = 0;
    let mut ran = 0;
    if !script.waypoints.is_empty() || peripherals.policy.is_some() {
        let _ = client.inputs.enqueue(ControlInput::StartPolicy);
    }
    let mut worker = SessionWorker {
        script,
        peripherals,
        client,
        start,
        step_s: cl.settings().chunk_step_ns as f64 * 1e-9,
        period_ns: cl.settings().period_ns,
        report: SessionReport::default(),
        tally: Tally::default(),
        next_chunk_step: 0,
        last: (0, Source::Hold),
        last_tick: 0,
    };
    let mut report = std::thread::scope(|s| {
        let loop_done = &loop_done;
        let worker = s.spawn(move || {
            let mut idle = false;
            loop {
                let finished = loop_done.load(Ordering::Acquire);
                let mut any = false;
                worker.operator_input();
                while let Some(r) = worker.client.records.dequeue() {
                    any = true;
                    worker.on_record(&r);
                    record(Some(&r), None);
                }
                while let Some(e) = worker.client.events.dequeue() {
                    any = true;
                    worker.on_event(&e);
                    record(None, Some(&e));
                }
                if finished && !any {
                    // One more pass after the loop ended drains what it left.
                    if idle {
                        break;
                    }
                    idle = true;
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            worker.finish()
        });
        while !stop.load(Ordering::Relaxed) && ticks.is_none_or(|n| ran < n) {
            let t = pacer.wait_next();
            if t.skipped > 0 {
                late_ticks += 1;
            }
            cl.tick(robot, &t);
            after_tick(robot);
            ran += 1;
        }
        loop_done.store(true, Ordering::Release);
        worker.join().unwrap_or_default()
    });
    report.late_ticks = late_ticks;
    report
}
