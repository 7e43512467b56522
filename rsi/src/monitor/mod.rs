//! The rollout monitor (paper eq. monitor): a non-real-time observer of a monitored
//! training rollout that proposes continue / recover / complete with a confidence, for
//! the control loop's gates to judge.
//!
//! It watches a temporal window of [`Snapshot`]s (the commanded actions, the joint state
//! and simulator state: object poses and contacts; training tools may read them, the
//! policy never does) and runs programmatic checks for a missed grasp, a slip during
//! transport, a release off target, a stall and a wrong (target-object) error. The
//! verdict also carries what the gates need: the geometric success check and the
//! object-holding test (`valid_transport`).
//!
//! A VLM judge can replace the programmatic proposal through [`judge`] (a process
//! speaking JSON lines); the default needs none.

pub mod judge;

use std::collections::VecDeque;

use control::joint::GRIPPERS;
use control::{Arm, DecisionKind, JointVector, MonitorDecision};
use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use sim_twin::Twin;
use sim_twin::scene::TaskSpec;

pub use crate::diagnosis::Failure;

/// One observation of the monitored episode (5 Hz).
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// Episode time, s.
    pub time_s: f64,
    /// The last commanded joint targets (the action history).
    pub command: JointVector,
    /// Measured joint positions.
    pub joints: JointVector,
    /// The task arm's gripper opening (0 closed .. 1 open).
    pub opening: f64,
    /// Tool centre point of the task arm, world frame, m.
    pub tcp: [f64; 3],
    /// The source object's position (bottom-face centre), world frame, m.
    pub source: [f64; 3],
    /// The source object's speed, m/s.
    pub source_speed: f64,
    /// How far the source's up axis has turned from how it stood when the episode
    /// began, deg.
    pub source_tilt_deg: f64,
    /// Both fingers of the task arm touch the source and it is off the table.
    pub held: bool,
    /// Largest displacement of any object other than the source and the target from
    /// where the episode began, m, and whether the task arm's fingers touch it.
    pub other_moved: (f64, bool),
    /// The task's success predicate.
    pub success: bool,
    /// The predicate's reason when it fails.
    pub reason: String,
}

/// The task a monitor watches, resolved on the scene.
#[derive(Clone, Debug)]
pub struct Watched {
    /// The scene's task.
    pub task: TaskSpec,
    /// Source object index.
    pub source: usize,
    /// Target anchor index.
    pub target: usize,
    /// The arm that does the task.
    pub arm: Arm,
    /// Every object's position when the episode began.
    pub start: Vec<[f64; 3]>,
    /// The source's up axis (its body z) when the episode began, world frame.
    pub source_up: Vector3<f64>,
}

fn xyz(p: &Isometry3<f64>) -> [f64; 3] {
    [p.translation.x, p.translation.y, p.translation.z]
}

/// Angle between two directions, deg (how far `up` has turned from `up_at_start`).
pub fn tilt_deg(up_at_start: &Vector3<f64>, up: &Vector3<f64>) -> f64 {
    let cos = up.dot(up_at_start) / (up.norm() * up_at_start.norm()).max(f64::MIN_POSITIVE);
    cos.clamp(-1.0, 1.0).acos().to_degrees()
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl Watched {
    /// Resolves `task` (source, target and arm from the compiled task) on `twin` as it is
    /// now (the episode's start).
    pub fn new(twin: &Twin, task: &TaskSpec, compiled: &motion::tasks::CompiledTask) -> Watched {
        let start = (0..twin.scene().spec.objects.len()).map(|i| xyz(&twin.object_pose(i))).collect();
        let source_up = twin.object_pose(compiled.source).rotation * Vector3::z();
        Watched {
            task: task.clone(),
            source: compiled.source,
            target: compiled.target,
            arm: compiled.arm,
            start,
            source_up,
        }
    }

    /// A snapshot of `twin` now, with `command` the last commanded targets.
    pub fn snapshot(&self, twin: &Twin, command: &JointVector, time_s: f64) -> Snapshot {
        let state = twin.measured_state();
        let arm_index = usize::from(self.arm == Arm::Right);
        let opening = state.position.0[GRIPPERS[arm_index]];
        let q = sim_twin::Station::arm_joints(&state.position, self.arm);
        let tool = twin.station().mount(self.arm) * twin.station().model.forward_kinematics(&q, opening).tcp;
        let source_pose = twin.object_pose(self.source);
        let source = xyz(&source_pose);
        let source_tilt_deg = tilt_deg(&self.source_up, &(source_pose.rotation * Vector3::z()));
        let held = twin.fingers_touch(self.arm, self.source) && !twin.object_touches_table(self.source);
        let mut other_moved = (0.0, false);
        for (i, start) in self.start.iter().enumerate() {
            if i == self.source || i == self.target {
                continue;
            }
            let d = dist(&xyz(&twin.object_pose(i)), start);
            if d > other_moved.0 {
                other_moved = (d, twin.fingers_touch(self.arm, i));
            }
        }
        let check = sim_twin::success::check(twin, &self.task);
        Snapshot {
            time_s,
            command: *command,
            joints: state.position,
            opening,
            tcp: xyz(&tool),
            source,
            source_speed: twin.object_velocity(self.source).norm(),
            source_tilt_deg,
            held,
            other_moved,
            success: check.success,
            reason: check.reason,
        }
    }
}

/// Thresholds of the programmatic checks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MonitorSettings {
    /// Snapshots kept, s of history.
    pub window_s: f64,
    /// No progress for this long is a stall, s.
    pub stall_s: f64,
    /// Largest command change that counts as standing still, rad (for the reason text).
    pub stall_command_rad: f64,
    /// Least approach of the hand to the object within the stall time that counts as
    /// progress, m.
    pub progress_m: f64,
    /// Largest object motion that still counts as no progress, m.
    pub stall_object_m: f64,
    /// A gripper closed (opening below this) near the object...
    pub closed_opening: f64,
    /// ... within this distance of it (TCP to object), m ...
    pub near_m: f64,
    /// ... for this long without holding it is a missed grasp, s.
    pub grasp_wait_s: f64,
    /// Height above its start at which the source counts as lifted, m.
    pub lift_m: f64,
    /// Speed below which a released object is at rest, m/s.
    pub rest_speed: f64,
    /// Displacement of another object that counts as a wrong-object error, m.
    pub other_moved_m: f64,
    /// Tilt of the source, never yet lifted, under an open hand that counts as knocking
    /// it: a missed grasp on its way, proposed while a correction can still grasp the
    /// object where it stands, deg. Without this check S3-1's open fingers tip the
    /// bottle over, the stall check fires seconds later, and no correction can grasp a
    /// bottle lying on its side and stand it on the shelf. It also fires on some grasps
    /// that would have held; the thresholds and stricter checks measured are in
    /// docs/results/rsi-loop.md.
    #[serde(default = "knock_tilt_default")]
    pub knock_tilt_deg: f64,
}

fn knock_tilt_default() -> f64 {
    5.0
}

impl Default for MonitorSettings {
    fn default() -> Self {
        MonitorSettings {
            window_s: 6.0,
            stall_s: 4.0,
            stall_command_rad: 0.02,
            progress_m: 0.02,
            stall_object_m: 0.005,
            closed_opening: 0.3,
            near_m: 0.08,
            grasp_wait_s: 1.0,
            lift_m: 0.02,
            rest_speed: 0.02,
            other_moved_m: 0.05,
            knock_tilt_deg: knock_tilt_default(),
        }
    }
}

/// A proposal and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    /// What goes to the gates.
    pub decision: MonitorDecision,
    /// The failure seen, if any.
    pub failure: Option<Failure>,
    /// Human-readable reason.
    pub reason: String,
    /// Whether the source has been held at any time in the episode.
    pub ever_held: bool,
}

/// The programmatic monitor (the default): the checks of the module docs on a window.
#[derive(Clone, Debug)]
pub struct ProgrammaticMonitor {
    settings: MonitorSettings,
    window: VecDeque<Snapshot>,
    start_z: Option<f64>,
    ever_held: bool,
    ever_lifted: bool,
    closed_near_since: Option<f64>,
}

impl ProgrammaticMonitor {
    /// A monitor for one episode.
    pub fn new(settings: MonitorSettings) -> Self {
        ProgrammaticMonitor {
            settings,
            window: VecDeque::new(),
            start_z: None,
            ever_held: false,
            ever_lifted: false,
            closed_near_since: None,
        }
    }

    /// Forgets the progress history (after a correction: the stall and grasp clocks
    /// start again from the state it left).
    pub fn restart_clocks(&mut self) {
        self.window.clear();
        self.closed_near_since = None;
    }

    /// Adds a snapshot and proposes, `observed_ns` its loop time.
    pub fn observe(&mut self, s: Snapshot, observed_ns: u64) -> Diagnosis {
        let c = &self.settings;
        let start_z = *self.start_z.get_or_insert(s.source[2]);
        let lifted = s.source[2] > start_z + c.lift_m;
        self.ever_held |= s.held;
        self.ever_lifted |= s.held && lifted;
        let near = dist(&s.tcp, &s.source) < c.near_m;
        if s.opening < c.closed_opening && near && !s.held {
            self.closed_near_since.get_or_insert(s.time_s);
        } else {
            self.closed_near_since = None;
        }
        let was_held = self.window.iter().any(|w| w.held);
        while self.window.front().is_some_and(|w| w.time_s < s.time_s - c.window_s) {
            self.window.pop_front();
        }
        self.window.push_back(s);
        let s = self.window.back().expect("just pushed");
        let decide = |kind, confidence: f32, failure: Option<Failure>, reason: String, transport: bool| Diagnosis {
            decision: MonitorDecision {
                kind,
                confidence,
                geometric_success: s.success,
                valid_transport: transport,
                observed_ns,
            },
            failure,
            reason,
            ever_held: self.ever_held,
        };
        if s.success {
            return decide(DecisionKind::Complete, 1.0, None, "the success predicate holds".into(), false);
        }
        if s.held {
            // Holding and off the table: a transport under way, whatever else.
            return decide(DecisionKind::Continue, 0.9, None, "the object is held".into(), lifted);
        }
        let at_rest = s.source_speed < c.rest_speed;
        if was_held && self.ever_lifted {
            // It was in the hand in this window and is not now.
            return if s.opening < c.closed_opening {
                decide(
                    DecisionKind::Recover,
                    0.9,
                    Some(Failure::Slip),
                    "the object left the closed gripper".into(),
                    false,
                )
            } else if at_rest {
                let reason = format!("released off target: {}", s.reason);
                decide(DecisionKind::Recover, 0.8, Some(Failure::ReleaseOffTarget), reason, false)
            } else {
                decide(DecisionKind::Continue, 0.6, None, "the released object is still moving".into(), false)
            };
        }
        if self.ever_lifted && at_rest {
            let reason = format!("released off target: {}", s.reason);
            return decide(DecisionKind::Recover, 0.8, Some(Failure::ReleaseOffTarget), reason, false);
        }
        if !self.ever_lifted && s.opening >= c.closed_opening && s.source_tilt_deg > c.knock_tilt_deg {
            let reason = format!("the open hand tipped the object {:.0} deg before grasping it", s.source_tilt_deg);
            return decide(DecisionKind::Recover, 0.8, Some(Failure::MissedGrasp), reason, false);
        }
        if let Some(since) = self.closed_near_since
            && s.time_s - since >= c.grasp_wait_s
        {
            let reason = format!("the gripper closed beside the object {:.1} s ago", s.time_s - since);
            return decide(DecisionKind::Recover, 0.8, Some(Failure::MissedGrasp), reason, false);
        }
        if s.other_moved.0 > c.other_moved_m {
            let how = if s.other_moved.1 { "is in the gripper" } else { "was pushed" };
            let reason = format!("another object {how} ({:.0} mm from its start)", 1e3 * s.other_moved.0);
            return decide(DecisionKind::Recover, 0.75, Some(Failure::WrongObject), reason, false);
        }
        if let Some(first) = self.window.front()
            && s.time_s - first.time_s >= c.stall_s - 1e-9
        {
            // Progress is task progress, not motion: the hand getting closer to the
            // object, or the object moving. A policy that wanders stalls as surely as
            // one that stands still.
            let span: Vec<&Snapshot> = self.window.iter().filter(|w| w.time_s >= s.time_s - c.stall_s - 1e-9).collect();
            let reach = |w: &Snapshot| dist(&w.tcp, &w.source);
            let before = span.first().map_or(f64::INFINITY, |w| reach(w));
            let closest = span.iter().map(|w| reach(w)).fold(f64::INFINITY, f64::min);
            let object = span.iter().map(|w| dist(&w.source, &s.source)).fold(0.0, f64::max);
            let moved = span
                .iter()
                .flat_map(|w| w.command.0.iter().zip(&s.command.0).map(|(a, b)| (a - b).abs()))
                .fold(0.0, f64::max);
            if before - closest < c.progress_m && object < c.stall_object_m {
                let how =
                    if moved < c.stall_command_rad { "the arms stand still" } else { "the hand does not get closer" };
                let reason = format!("no progress for {:.1} s ({how})", c.stall_s);
                return decide(DecisionKind::Recover, 0.7, Some(Failure::Stall), reason, false);
            }
        }
        decide(DecisionKind::Continue, 0.5, None, "no failure seen".into(), false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap(t: f64) -> Snapshot {
        Snapshot {
            time_s: t,
            command: JointVector([0.0; 14]),
            joints: JointVector([0.0; 14]),
            opening: 1.0,
            tcp: [0.0, 0.0, 0.3],
            source: [0.3, 0.0, 0.0],
            source_speed: 0.0,
            source_tilt_deg: 0.0,
            held: false,
            other_moved: (0.0, false),
            success: false,
            reason: "not there".into(),
        }
    }

    fn run(m: &mut ProgrammaticMonitor, s: Snapshot) -> Diagnosis {
        m.observe(s, 0)
    }

    #[test]
    fn a_still_policy_stalls_after_the_stall_time() {
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        for k in 0..20 {
            let d = run(&mut m, snap(k as f64 * 0.2));
            assert_eq!(d.failure, None, "at {k}");
        }
        let d = run(&mut m, snap(4.0));
        assert_eq!((d.decision.kind, d.failure), (DecisionKind::Recover, Some(Failure::Stall)));
        // Wandering is no progress; approaching the object is.
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        let mut wandering = None;
        for k in 0..=30 {
            let mut s = snap(k as f64 * 0.2);
            s.command.0[0] = 0.01 * k as f64;
            wandering = wandering.or(run(&mut m, s).failure.map(|_| k));
        }
        assert_eq!(wandering, Some(20));
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        for k in 0..=30 {
            let mut s = snap(k as f64 * 0.2);
            s.tcp = [0.3, 0.0, 0.3 - 0.008 * k as f64];
            assert_eq!(run(&mut m, s).failure, None, "at {k}");
        }
    }

    #[test]
    fn closing_beside_the_object_is_a_missed_grasp_and_a_drop_is_a_slip() {
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        for k in 0..6 {
            let mut s = snap(k as f64 * 0.2);
            s.tcp = [0.3, 0.0, 0.05];
            s.opening = 0.1;
            s.command.0[1] = k as f64;
            let d = run(&mut m, s);
            assert_eq!(d.failure.is_some(), k == 5, "at {k}: {d:?}");
            if k == 5 {
                assert_eq!(d.failure, Some(Failure::MissedGrasp));
            }
        }
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        run(&mut m, snap(0.0));
        let mut held = snap(0.2);
        (held.held, held.source, held.opening) = (true, [0.3, 0.0, 0.1], 0.2);
        let d = run(&mut m, held.clone());
        assert!(d.decision.valid_transport && d.decision.kind == DecisionKind::Continue);
        let mut dropped = held;
        (dropped.time_s, dropped.held, dropped.source[2]) = (0.4, false, 0.0);
        assert_eq!(run(&mut m, dropped.clone()).failure, Some(Failure::Slip));
        // Opened and at rest away from the goal: a release off target.
        (dropped.time_s, dropped.opening) = (0.6, 1.0);
        assert_eq!(run(&mut m, dropped).failure, Some(Failure::ReleaseOffTarget));
    }

    #[test]
    fn an_open_hand_tipping_the_source_is_a_missed_grasp_before_it_falls() {
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        let mut first = None;
        for k in 0..10 {
            let mut s = snap(k as f64 * 0.2);
            s.tcp = [0.3, 0.02, 0.08];
            s.source_tilt_deg = 3.0 * k as f64;
            first = first.or(run(&mut m, s).failure.map(|f| (k, f)));
        }
        assert_eq!(first, Some((2, Failure::MissedGrasp)), "6 deg is past the 5 deg threshold");
        // A closing hand tilts what it grasps, and a lifted object tilts in transport.
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        let mut s = snap(0.0);
        (s.opening, s.source_tilt_deg) = (0.1, 20.0);
        assert_eq!(run(&mut m, s.clone()).failure, None);
        (s.time_s, s.held, s.source[2]) = (0.2, true, 0.1);
        run(&mut m, s.clone());
        (s.time_s, s.held, s.opening) = (0.4, false, 1.0);
        assert_ne!(run(&mut m, s).failure, Some(Failure::MissedGrasp));
    }

    #[test]
    fn success_completes_and_another_object_moved_is_a_wrong_object() {
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        let mut s = snap(0.0);
        s.other_moved = (0.08, true);
        let d = run(&mut m, s.clone());
        assert_eq!(d.failure, Some(Failure::WrongObject));
        s.success = true;
        let d = run(&mut m, s);
        assert_eq!(d.decision.kind, DecisionKind::Complete);
        assert!(d.decision.geometric_success);
    }
}
