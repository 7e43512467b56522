//! The Piper arm driver: two arms on two buses behind [`control::Robot`].
//!
//! Every tick, [`PiperStation::read_state`](control::Robot::read_state) drains both
//! buses (bounded), stamps frames with the driver's clock and assembles the 14-d state;
//! [`write_command`](control::Robot::write_command) sends three joint-target frames (or
//! six MIT frames) and one gripper frame per arm. Nothing there blocks or allocates.
//!
//! Faults are typed ([`control::FaultSet`]): arm status, motor and gripper status bits,
//! stale feedback per frame group, bus health (error-passive or bus-off), an enable
//! that was not confirmed. The control core answers every fault with a controlled stop.
//! An arm e-stop or collision is latched here and never cleared automatically: only
//! [`PiperStation::acknowledge`] clears it, and only once the arm stopped reporting it.
//! After bus-off the driver reopens the bus at most
//! [`DriverConfig::max_bus_reopens`] times, each with an event saying why.

mod arm;
mod feedback;
mod guard;
mod station;

pub use arm::{BusCounters, MAX_FRAMES_PER_POLL, PiperArm};
pub use feedback::ArmFeedback;
pub use guard::DriveGuard;
pub use station::{DriverClock, DriverError, PiperStation, StartupError};

use control::Arm;
use serde::{Deserialize, Serialize};

use crate::can::BusHealth;

/// How joints are commanded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CommandMode {
    /// Joint position targets, 0x155..0x157 (the arm's own servo).
    #[default]
    JointPosition,
    /// Per-joint MIT frames, 0x15A..0x15F, with the command's gains or the configured ones.
    Mit,
}

/// Driver settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriverConfig {
    /// Joint command frames.
    pub command_mode: CommandMode,
    /// Speed percentage of the mode frame, 0..=100.
    pub speed_percent: u8,
    /// Gripper stroke at opening 1.0, mm (Piper: 70).
    pub gripper_stroke_mm: f64,
    /// Gripper effort limit, N*m (0..5).
    pub gripper_effort_nm: f64,
    /// Joint, gripper and high-speed feedback older than this is stale, ns.
    pub stale_after_ns: u64,
    /// Arm status and low-speed feedback older than this is stale, ns.
    pub status_stale_after_ns: u64,
    /// An enable not confirmed within this is a fault, ns.
    pub enable_timeout_ns: u64,
    /// Bus reopen attempts after bus-off before the bus counts as lost.
    pub max_bus_reopens: u32,
    /// MIT position gains J1..J6 (used when the command carries none).
    pub mit_kp: [f64; 6],
    /// MIT velocity gains J1..J6.
    pub mit_kd: [f64; 6],
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig {
            command_mode: CommandMode::JointPosition,
            speed_percent: 100,
            gripper_stroke_mm: 70.0,
            gripper_effort_nm: 1.0,
            stale_after_ns: 25_000_000,
            status_stale_after_ns: 250_000_000,
            enable_timeout_ns: 500_000_000,
            max_bus_reopens: 3,
            mit_kp: [10.0; 6],
            mit_kd: [0.8; 6],
        }
    }
}

/// Something the driver wants logged (drained by a non-real-time thread).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum DriverEvent {
    /// The bus controller changed state.
    BusHealth {
        /// Which arm's bus.
        #[serde(serialize_with = "arm_name")]
        arm: Arm,
        /// New state.
        health: BusHealth,
    },
    /// The bus was reopened.
    BusReopened {
        /// Which arm's bus.
        #[serde(serialize_with = "arm_name")]
        arm: Arm,
        /// Attempt number (1-based).
        attempt: u32,
        /// Why.
        reason: &'static str,
    },
    /// Reopening failed.
    BusReopenFailed {
        /// Which arm's bus.
        #[serde(serialize_with = "arm_name")]
        arm: Arm,
        /// Attempt number.
        attempt: u32,
    },
    /// Reopen attempts are exhausted: the bus stays down until a restart.
    BusLost {
        /// Which arm's bus.
        #[serde(serialize_with = "arm_name")]
        arm: Arm,
        /// Attempts made.
        reopens: u32,
    },
}

fn arm_name<S: serde::Serializer>(arm: &Arm, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(match arm {
        Arm::Left => "left",
        Arm::Right => "right",
    })
}
