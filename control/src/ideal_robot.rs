//! An in-memory robot that tracks every command exactly: the reference plant for tests and benchmarks.

use crate::command::JointCommand;
use crate::joint::JointVector;
use crate::robot::{FaultSet, Robot};
use crate::state::RobotState;

/// A robot whose joints reach each commanded position by the next tick.
///
/// Velocity is the finite difference of consecutive positions, effort is zero.
/// Time advances only through [`Robot::advance_time`], so runs are deterministic.
/// Faults can be injected with [`IdealRobot::inject_faults`].
#[derive(Clone, Debug)]
pub struct IdealRobot {
    state: RobotState,
    enabled: bool,
    faults: FaultSet,
    commands_received: u64,
    pending: Option<JointVector>,
}

impl IdealRobot {
    /// A robot at rest at `position` (rad; grippers normalized), time 0.
    pub fn new(position: JointVector) -> Self {
        IdealRobot {
            state: RobotState { position, ..RobotState::default() },
            enabled: false,
            faults: FaultSet::NONE,
            commands_received: 0,
            pending: None,
        }
    }

    /// Sets the faults the robot reports from now on.
    pub fn inject_faults(&mut self, faults: FaultSet) {
        self.faults = faults;
    }

    /// Number of commands written so far.
    pub fn commands_received(&self) -> u64 {
        self.commands_received
    }

    /// True after [`Robot::enable`], false after [`Robot::disable`].
    pub fn is_enabled(&self) -> bool {
        self.enabled
    }
}

/// Errors of [`IdealRobot`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum IdealRobotError {
    /// A command arrived while the drives were disabled.
    #[error("command while the drives are disabled")]
    Disabled,
}

impl Robot for IdealRobot {
    type Error = IdealRobotError;

    fn read_state(&mut self) -> Result<RobotState, Self::Error> {
        Ok(self.state)
    }

    fn write_command(&mut self, command: &JointCommand) -> Result<(), Self::Error> {
        if !self.enabled {
            return Err(IdealRobotError::Disabled);
        }
        self.commands_received += 1;
        self.pending = Some(command.position);
        Ok(())
    }

    fn enable(&mut self) -> Result<(), Self::Error> {
        self.enabled = true;
        Ok(())
    }

    fn disable(&mut self) -> Result<(), Self::Error> {
        self.enabled = false;
        Ok(())
    }

    fn faults(&self) -> FaultSet {
        self.faults
    }

    fn advance_time(&mut self, dt_ns: u64) {
        let dt = dt_ns as f64 * 1e-9;
        if let Some(target) = self.pending.take() {
            for i in 0..target.0.len() {
                self.state.velocity[i] = if dt > 0.0 { (target[i] - self.state.position[i]) / dt } else { 0.0 };
            }
            self.state.position = target;
        } else {
            self.state.velocity = JointVector::ZERO;
        }
        self.state.time_ns += dt_ns;
    }
}
