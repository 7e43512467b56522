//! What the robot reports each tick: joint positions, velocities, efforts and a timestamp.

use serde::{Deserialize, Serialize};

use crate::joint::JointVector;

/// Measured state of the dual-arm station at one instant.
///
/// Revolute joints in rad, rad/s and N*m; grippers as normalized opening
/// (0 = closed .. 1 = open), its rate in 1/s and the gripper motor effort in N*m.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct RobotState {
    /// Monotonic time of the measurement, ns, on the loop's clock (sim time in the twin).
    pub time_ns: u64,
    /// Joint positions (rad; grippers normalized 0..1).
    pub position: JointVector,
    /// Joint velocities (rad/s; grippers 1/s).
    pub velocity: JointVector,
    /// Joint efforts (N*m).
    pub effort: JointVector,
}

impl RobotState {
    /// True when every field is finite.
    pub fn is_finite(&self) -> bool {
        self.position.is_finite() && self.velocity.is_finite() && self.effort.is_finite()
    }
}
