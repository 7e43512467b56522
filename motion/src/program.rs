//! Waypoint programs (paper appendix B.2): the stored form of a demonstration for one
//! subtask — a grasp, the object route's place pose, and tool waypoints each tied to the
//! object it is relative to (its anchor) — generated once on the nominal scene and
//! re-grounded to every reset by eq. reset_regrounding:
//! `T~_ee^j = T_r(j)^cur (T-bar_r(j))^-1 T-bar_ee^j`. Making one for a task is
//! [`crate::authoring`]'s.

use control::Arm;
use nalgebra::Isometry3;

use crate::grasps::GraspCandidate;
use crate::tasks::CompiledTask;

/// Height of the retract above the release pose, m (with a lowered pre-place, the
/// retract rises as far as the pre-place: the same reach limit applies to both).
pub const RETRACT_M: f64 = 0.10;

/// The object a waypoint moves with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Anchor {
    /// The object being moved (pick side).
    Source,
    /// The target anchor (place side).
    Target,
}

/// What a waypoint is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Backed off from the grasp along the approach.
    PreGrasp,
    /// Fingers around the part.
    Grasp,
    /// Straight above the grasp.
    Lift,
    /// Above everything in the way (optional).
    Bypass,
    /// Straight above the place pose.
    PrePlace,
    /// Where the gripper opens.
    Place,
    /// Straight above the release.
    Retract,
}

/// A stored tool waypoint.
#[derive(Clone, Debug, PartialEq)]
pub struct Waypoint {
    /// What it is.
    pub role: Role,
    /// What it moves with.
    pub anchor: Anchor,
    /// Tool pose when the program was made (world).
    pub tcp: Isometry3<f64>,
    /// The anchor's pose when the program was made (world).
    pub anchor_pose: Isometry3<f64>,
}

impl Waypoint {
    /// Eq. reset_regrounding: the waypoint for the anchor now at `current` (world).
    pub fn reground(&self, current: &Isometry3<f64>) -> Isometry3<f64> {
        current * self.anchor_pose.inverse() * self.tcp
    }
}

/// A subtask's stored program.
#[derive(Clone, Debug, PartialEq)]
pub struct Program {
    /// The subtask.
    pub task: CompiledTask,
    /// The arm that does it.
    pub arm: Arm,
    /// The grasp (object-relative).
    pub grasp: GraspCandidate,
    /// True when the object is turned upright to go into a narrow container.
    pub upright: bool,
    /// Waypoints in execution order.
    pub waypoints: Vec<Waypoint>,
}

impl Program {
    /// The waypoint of a role (the first one).
    pub fn waypoint(&self, role: Role) -> Option<&Waypoint> {
        self.waypoints.iter().find(|w| w.role == role)
    }

    /// The object's pose at release, relative to the target (from the place waypoint and
    /// the grasp), for comparing the settled pose with the reset-adjusted target.
    pub fn place_in_target(&self) -> Option<Isometry3<f64>> {
        let w = self.waypoint(Role::Place)?;
        Some(w.anchor_pose.inverse() * w.tcp * self.grasp.tcp_in_object.inverse())
    }
}

/// Why no program was made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ProgramError {
    /// No grasp candidate passed screening.
    #[error("{task}: no grasp passed screening ({reasons})")]
    NoGrasp {
        /// Task id.
        task: String,
        /// Counts per screening reason.
        reasons: String,
    },
    /// The generator was set up for another task only.
    #[error("{0}: no program was made for it (the generator was set up for another task)")]
    NotMade(String),
    /// No screened grasp had a reachable place (after the bounded adjustments).
    #[error("{task}: no grasp reaches a place pose (tried {grasps} grasps x {adjustments} adjustments)")]
    NoPlace {
        /// Task id.
        task: String,
        /// Grasps tried.
        grasps: usize,
        /// Place adjustments per grasp.
        adjustments: usize,
    },
}
