//! The trial cycle of an evaluation with a start pose (`[evaluation] start_pose`): after
//! each trial's mark, and before the first, the arms brake to rest and move to the start
//! pose; the next trial starts at the operator's "next" once they are there (a "next"
//! that comes earlier waits for it), so every trial starts where `embodirsi eval`'s
//! episodes do and ALOHA's evaluations reset the arms. The move reaches the loop as
//! policy chunks, like the waypoint script's, so the limiter and the watchdog hold as
//! for any policy; the policy itself is asked only while a trial runs.

use control::{ClientPorts, ControlInput, JointVector, Source, TickRecord};

use super::{REST_SPEED, Waypoint, WaypointScript};

/// Largest joint error at which the arms are at the start pose, rad (grippers: opening).
pub const AT_START_RAD: f64 = 0.02;
/// Time beyond the move's own after which the cycle stops waiting for the pose, s.
const MOVE_SLACK_S: f64 = 5.0;

/// Where the cycle is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// The last trial was marked: waiting for the arms to come to rest (Hold).
    Braking,
    /// Moving to the start pose.
    Moving,
    /// At the start pose, holding: waiting for "next".
    Ready,
    /// A trial runs: the policy has the arms.
    Trial,
}

/// The cycle's state. See the module docs.
pub struct TrialCycle {
    start_pose: JointVector,
    move_s: f64,
    step_s: f64,
    phase: Phase,
    next_pending: bool,
    /// The move, once the policy source has the arms: the script and where it started.
    script: Option<(WaypointScript, JointVector)>,
    next_chunk_step: u64,
}

impl TrialCycle {
    /// A cycle to `start_pose` (moves taking `move_s`, policy steps of `step_s`), which
    /// begins by bringing the arms there for the first trial.
    pub fn new(start_pose: [f64; 14], move_s: f64, step_s: f64) -> TrialCycle {
        TrialCycle {
            start_pose: JointVector(start_pose),
            move_s,
            step_s,
            phase: Phase::Braking,
            next_pending: false,
            script: None,
            next_chunk_step: 0,
        }
    }

    /// Where the cycle is.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Whether the policy may be asked now (only while a trial runs).
    pub fn feeds_policy(&self) -> bool {
        self.phase == Phase::Trial
    }

    /// The operator's "next": true when the trial may start now; otherwise it starts once
    /// the arms are at the start pose ([`Self::on_record`] says when).
    pub fn on_next(&mut self) -> bool {
        match self.phase {
            Phase::Ready => true,
            Phase::Trial => false,
            Phase::Braking | Phase::Moving => {
                self.next_pending = true;
                false
            }
        }
    }

    /// The trial has started.
    pub fn started(&mut self) {
        self.phase = Phase::Trial;
        self.next_pending = false;
    }

    /// The trial was marked (the loop is told to end the episode): back to the start pose.
    pub fn on_mark(&mut self) {
        self.phase = Phase::Braking;
    }

    /// One tick record: drives the move (chunks, the loop's inputs). Returns true when a
    /// "next" that waited may start the trial now.
    pub fn on_record(&mut self, r: &TickRecord, client: &mut ClientPorts<'_>) -> bool {
        let at_rest = r.state.velocity.0.iter().all(|v| v.abs() < REST_SPEED);
        match self.phase {
            Phase::Trial => false,
            Phase::Braking => {
                if r.source == Source::Hold && at_rest {
                    let _ = client.inputs.enqueue(ControlInput::StartPolicy);
                    self.phase = Phase::Moving;
                    self.script = None;
                }
                false
            }
            Phase::Moving => {
                match r.source {
                    Source::Policy => self.feed_move(r, client, at_rest),
                    // A watchdog or fault stop: once re-armed, brake and move again.
                    Source::Stopped => self.phase = Phase::Braking,
                    _ => {}
                }
                false
            }
            Phase::Ready => {
                if self.next_pending && r.source == Source::Hold {
                    self.next_pending = false;
                    return true;
                }
                false
            }
        }
    }

    fn feed_move(&mut self, r: &TickRecord, client: &mut ClientPorts<'_>, at_rest: bool) {
        let (script, from) = self.script.get_or_insert_with(|| {
            let to = Waypoint { at_s: self.move_s, position: self.start_pose.0 };
            (WaypointScript { waypoints: vec![to] }, r.state.position)
        });
        if let Some(c) = script.next_chunk(r.policy_step, &mut self.next_chunk_step, self.step_s, from) {
            let _ = client.policy_chunks.enqueue(c);
        }
        let elapsed_s = r.policy_step as f64 * self.step_s;
        let error = self.start_pose.max_abs_diff(&r.state.position);
        let arrived = elapsed_s >= self.move_s && error <= AT_START_RAD && at_rest;
        if arrived || elapsed_s > self.move_s + MOVE_SLACK_S {
            if !arrived {
                eprintln!(
                    "evaluation: the arms did not reach the start pose within {AT_START_RAD} rad \
                     ({error:.3} rad off after {elapsed_s:.1} s); holding there"
                );
            }
            let _ = client.inputs.enqueue(ControlInput::EndEpisode);
            self.phase = Phase::Ready;
            self.script = None;
            self.next_chunk_step = 0;
            eprintln!("evaluation: at the start pose; reset the scene, then next");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::{ControlLoop, IdealRobot, LockstepPacer, LoopChannels, LoopConfig, Pacer, Robot, RunMode};

    /// An evaluation loop on an ideal robot: the cycle brakes, moves to the start pose,
    /// holds, and a "next" given while moving starts the trial at policy step 0 there.
    #[test]
    fn the_arms_move_to_the_start_pose_and_next_waits_for_it() {
        let config = LoopConfig { mode: RunMode::Evaluation, ..LoopConfig::default() };
        let settings = config.validate().unwrap();
        let start = JointVector::from_arms([0.3, 1.2, -0.9, 0.1, 0.2, 0.0, 0.2], [-0.2, 0.9, -1.1, 0.0, 0.0, 0.1, 0.8]);
        let home = JointVector::from_arms([0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5], [0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5]);
        let mut robot = IdealRobot::new(start);
        robot.enable().unwrap();
        let mut channels = Box::new(LoopChannels::new());
        let (ports, mut client) = channels.split();
        let mut cl = ControlLoop::new(settings.clone(), ports, &robot.read_state().unwrap());
        let mut cycle = TrialCycle::new(home.0, 1.0, settings.chunk_step_ns as f64 * 1e-9);
        let mut pacer = LockstepPacer::new(settings.period_ns);
        let (mut asked_next, mut started_at) = (false, None);
        for _ in 0..5000 {
            let t = pacer.wait_next();
            cl.tick(&mut robot, &t);
            while let Some(r) = client.records.dequeue() {
                if cycle.phase() == Phase::Moving && r.policy_step > 10 && !asked_next {
                    assert!(!cycle.on_next(), "next waits while the arms move");
                    asked_next = true;
                }
                if cycle.on_record(&r, &mut client) {
                    let _ = client.inputs.enqueue(ControlInput::StartPolicy);
                    cycle.started();
                    started_at = Some(r.state.position);
                }
                if let Some(at) = started_at
                    && cycle.phase() == Phase::Trial
                    && r.source == Source::Policy
                {
                    assert!(r.policy_step < 2, "the trial's steps count from 0: {}", r.policy_step);
                    assert!(home.max_abs_diff(&at) <= AT_START_RAD, "started {at:?}");
                    return;
                }
            }
            while client.events.dequeue().is_some() {}
        }
        panic!("the trial never started: {:?}", cycle.phase());
    }
}
