//! What went wrong in an episode ([`Failure`], diagnosed by the monitor during the
//! rollout) and which reset it points at ([`Subject`], attributed after the round): the
//! vocabulary the monitor, the judge and the attribution share.

use serde::{Deserialize, Serialize};

/// What the monitor diagnosed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// The gripper closed near the object but the object was not picked up.
    MissedGrasp,
    /// The object left the closed gripper on its way to the target.
    Slip,
    /// The object was let go and came to rest without the goal relation.
    ReleaseOffTarget,
    /// Neither the arms nor the object made progress for the stall time.
    Stall,
    /// Another object than the task's source was picked up or pushed.
    WrongObject,
}

impl Failure {
    /// Snake-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Failure::MissedGrasp => "missed_grasp",
            Failure::Slip => "slip",
            Failure::ReleaseOffTarget => "release_off_target",
            Failure::Stall => "stall",
            Failure::WrongObject => "wrong_object",
        }
    }
}

/// A reset subject of a task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Subject {
    /// The reset of the object to move.
    Source,
    /// The reset of the target anchor.
    Target,
    /// Neither reset explains the failure.
    Neither,
}
