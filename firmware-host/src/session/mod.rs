//! A control session on the station: the loop, paced, driving a [`Robot`] from a
//! waypoint script, with the events and figures a technician reads afterwards.
//!
//! Chunks come from an out-of-process policy through the bridge ([`PolicySource`]:
//! requested early enough on a worker thread), or, without one, from waypoints in the
//! config, fed to the loop as 50 Hz action chunks exactly as a policy's would be.

use std::sync::atomic::{AtomicBool, Ordering};

use control::{
    ActionChunk, ClientPorts, ControlInput, ControlLoop, Event, FaultSet, JointVector, Pacer, Robot, Source, StopCause,
    TickRecord,
};
use serde::{Deserialize, Serialize};

pub mod live;
mod peripherals;
mod threaded;
pub mod trials;

pub use peripherals::{LeaderFeed, Peripherals, PolicySource};
pub use threaded::{StatusLine, run_threaded};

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

    /// The chunk to send after a record at `policy_step`, when one is due: from the
    /// next step, every 25 steps, asked 5 steps before the last runs out (`next` keeps
    /// the step the next one is due at; 0 at the start).
    pub fn next_chunk(
        &self,
        policy_step: u64,
        next: &mut u64,
        step_s: f64,
        start: &JointVector,
    ) -> Option<ActionChunk> {
        if policy_step + 5 < *next {
            return None;
        }
        let from = policy_step + 1;
        *next = from + 25;
        Some(self.chunk(from, step_s, start))
    }

    /// The last waypoint's position.
    pub fn goal(&self) -> Option<JointVector> {
        self.waypoints.last().map(|w| JointVector(w.position))
    }
}

/// Operator commands the report lists; later ones are applied, not listed.
pub const MAX_LOGGED_COMMANDS: usize = 1000;
/// Loop events the report lists: this many source changes and faults, and this many
/// others.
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
    /// The loop's events, as JSON lines (the first [`MAX_LISTED_EVENTS`] source changes
    /// and faults, and as many others).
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
    /// What the cameras did, in a run with cameras.
    pub cameras: Option<crate::vision::CameraStats>,
    /// What the live view did, when it ran.
    pub live: Option<::live::LiveStats>,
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
    /// Source changes and faults listed in the report.
    key_events_listed: usize,
    /// Other events listed.
    other_events_listed: usize,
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
        // log keeps them all). Who has the arms and the faults have a bound of their own,
        // so that a flood of others (a policy the limiter clips every tick) cannot hide
        // how the run ended.
        let key = matches!(e.event, Event::SourceChanged { .. } | Event::Fault { .. });
        let listed = if key { &mut self.key_events_listed } else { &mut self.other_events_listed };
        if *listed < MAX_LISTED_EVENTS {
            *listed += 1;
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

#[cfg(test)]
mod tests {
    use super::*;
    use control::{Event, Source, TimedEvent};

    #[test]
    fn a_flood_of_limiter_events_does_not_hide_how_the_run_ended() {
        let mut tally = Tally::default();
        let mut report = SessionReport::default();
        let limited = Event::Limited(control::limiter::Interventions::default());
        for tick in 0..(MAX_LISTED_EVENTS as u64 + 50) {
            tally.event(&mut report, &TimedEvent { tick, time_ns: tick, event: limited });
        }
        let stop =
            Event::SourceChanged { from: Source::Policy, to: Source::Stopped, stop_cause: Some(StopCause::Fault) };
        tally.event(&mut report, &TimedEvent { tick: 99_999, time_ns: 99_999, event: stop });
        assert_eq!(report.events_not_listed, 50);
        assert_eq!(report.events.len(), MAX_LISTED_EVENTS + 1);
        assert!(report.events.last().unwrap().contains("\"to\":\"stopped\""), "{:?}", report.events.last());
        assert_eq!(report.stop_cause.as_deref(), Some("fault"));
    }
}
