//! The robot interface: the one seam that both the CAN driver and the simulation twin implement.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::command::JointCommand;
use crate::state::RobotState;

/// Faults a robot reports, as a bit set (either arm).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct FaultSet(pub u32);

impl FaultSet {
    /// No fault.
    pub const NONE: FaultSet = FaultSet(0);
    /// The arm's own emergency stop is active (Piper arm status 1).
    pub const ARM_ESTOP: FaultSet = FaultSet(1 << 0);
    /// The arm detected a collision (Piper arm status 7).
    pub const COLLISION: FaultSet = FaultSet(1 << 1);
    /// Feedback is stale or the bus is down (no fresh frames within budget, bus-off).
    pub const COMMUNICATION: FaultSet = FaultSet(1 << 2);
    /// A motor driver reports an error (over-current, sensor, driver fault).
    pub const MOTOR: FaultSet = FaultSet(1 << 3);
    /// A motor or driver is over temperature.
    pub const OVER_TEMPERATURE: FaultSet = FaultSet(1 << 4);
    /// Supply voltage too low.
    pub const LOW_VOLTAGE: FaultSet = FaultSet(1 << 5);
    /// A joint left its limits or the robot reported a limit error.
    pub const JOINT_LIMIT: FaultSet = FaultSet(1 << 6);
    /// The drives are not enabled although the loop expects them to be.
    pub const NOT_ENABLED: FaultSet = FaultSet(1 << 7);
    /// A sensor the policy acts on (a camera) stopped delivering or went stale; raised
    /// by the process that reads it ([`crate::ControlInput::SensorFault`]), not by the
    /// robot.
    pub const SENSOR: FaultSet = FaultSet(1 << 8);

    /// True when no bit is set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// True when every bit of `other` is set here.
    pub const fn contains(self, other: FaultSet) -> bool {
        self.0 & other.0 == other.0
    }

    /// Union of two sets.
    pub const fn union(self, other: FaultSet) -> FaultSet {
        FaultSet(self.0 | other.0)
    }
}

impl fmt::Display for FaultSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const NAMES: [&str; 9] = [
            "arm_estop",
            "collision",
            "communication",
            "motor",
            "over_temperature",
            "low_voltage",
            "joint_limit",
            "not_enabled",
            "sensor",
        ];
        if self.is_empty() {
            return write!(f, "none");
        }
        let mut first = true;
        for (bit, name) in NAMES.iter().enumerate() {
            if self.0 & (1 << bit) != 0 {
                if !first {
                    write!(f, "|")?;
                }
                write!(f, "{name}")?;
                first = false;
            }
        }
        Ok(())
    }
}

/// A dual-arm robot the control loop can drive: the CAN driver on hardware, the
/// rapier twin in simulation, [`crate::IdealRobot`] in tests and benchmarks.
///
/// Every method is called from the real-time thread and must not block for
/// longer than a fraction of a tick, allocate or panic.
pub trait Robot {
    /// Error of a failed read or write (the loop treats it as a communication fault).
    type Error: fmt::Debug;

    /// Latest measured state. Units and frames as in [`RobotState`].
    fn read_state(&mut self) -> Result<RobotState, Self::Error>;

    /// Sends one command; it must already be inside the robot's limits (the loop's limiter ran).
    fn write_command(&mut self, command: &JointCommand) -> Result<(), Self::Error>;

    /// Powers the drives so they follow commands.
    fn enable(&mut self) -> Result<(), Self::Error>;

    /// Powers the drives down (they stop following commands).
    fn disable(&mut self) -> Result<(), Self::Error>;

    /// Faults currently reported by the robot.
    fn faults(&self) -> FaultSet;

    /// Called once per tick after [`Robot::write_command`] with the tick period, ns.
    /// A simulated robot advances its world by `dt_ns` here (lockstep); hardware
    /// ignores it (the default).
    fn advance_time(&mut self, dt_ns: u64) {
        let _ = dt_ns;
    }
}
