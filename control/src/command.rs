//! What the loop sends the robot each tick: position targets with optional feed-forward and gains.

use serde::{Deserialize, Serialize};

use crate::joint::JointVector;

/// Per-joint PD gains for drives that accept them (e.g. Piper MIT mode).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gains {
    /// Position gain, N*m/rad (gripper: N*m per unit opening).
    pub kp: JointVector,
    /// Velocity gain, N*m*s/rad (gripper: N*m*s per unit opening).
    pub kd: JointVector,
}

impl Gains {
    /// True when every gain is finite and non-negative.
    pub fn is_valid(&self) -> bool {
        self.kp.0.iter().chain(self.kd.0.iter()).all(|g| g.is_finite() && *g >= 0.0)
    }
}

/// One command to the dual-arm station.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct JointCommand {
    /// Position targets (rad; grippers normalized opening 0 = closed .. 1 = open).
    pub position: JointVector,
    /// Optional velocity feed-forward (rad/s; grippers 1/s). After the limiter this
    /// is the finite-difference velocity of the limited targets.
    pub velocity: Option<JointVector>,
    /// Optional PD gains; `None` leaves the drive's configured gains.
    pub gains: Option<Gains>,
}

impl JointCommand {
    /// A pure position command.
    pub const fn position(position: JointVector) -> Self {
        JointCommand { position, velocity: None, gains: None }
    }
}
