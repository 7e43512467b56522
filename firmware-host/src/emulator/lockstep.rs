//! The driver and the emulator in one process, in lockstep: each control tick the
//! driver reads and writes real Piper frames over the emulated bus, then the emulator
//! steps the twin by the tick's period. Deterministic (Unix datagrams arrive at once and
//! in order), so a run through CAN can be compared with the same run on the twin.

use std::path::Path;

use control::{FaultSet, JointCommand, Robot, RobotState};
use sim_twin::Twin;

use super::{Emulator, EmulatorSettings};
use crate::can::BusError;
use crate::can::emulated::{EmulatedBus, Side as BusSide};
use crate::driver::{DriverClock, DriverConfig, DriverError, PiperStation, StartupError};

/// Driver and emulator, stepped together; a [`Robot`] for the control loop.
pub struct LockstepRig {
    /// The driver (host side of both buses).
    pub station: PiperStation<EmulatedBus>,
    /// The emulator (device side).
    pub emulator: Emulator,
}

impl LockstepRig {
    /// Both sides of buses `can0` / `can1` in `dir`, the emulator moving `twin`.
    pub fn new(
        twin: Twin,
        dir: &Path,
        driver: DriverConfig,
        settings: EmulatorSettings,
    ) -> Result<LockstepRig, BusError> {
        let emulator = Emulator::new(twin, dir, ["can0", "can1"], settings, false)?;
        let station = PiperStation::new(
            EmulatedBus::open(dir, "can0", BusSide::Host)?,
            EmulatedBus::open(dir, "can1", BusSide::Host)?,
            driver,
            DriverClock::Lockstep { now_ns: 0 },
        );
        Ok(LockstepRig { station, emulator })
    }

    /// Runs the driver's startup (feedback, enable confirmed) with the emulator stepping.
    pub fn startup(&mut self, timeout_ns: u64) -> Result<(), StartupError> {
        let (station, emulator) = (&mut self.station, &mut self.emulator);
        // Let the first feedback arrive.
        emulator.step();
        station.advance_time(emulator.step_ns());
        station.startup_with(timeout_ns, |s| {
            emulator.step();
            s.advance_time(emulator.step_ns());
        })
    }
}

impl Robot for LockstepRig {
    type Error = DriverError;

    fn read_state(&mut self) -> Result<RobotState, DriverError> {
        self.station.read_state()
    }

    fn write_command(&mut self, command: &JointCommand) -> Result<(), DriverError> {
        self.station.write_command(command)
    }

    fn enable(&mut self) -> Result<(), DriverError> {
        self.station.enable()
    }

    fn disable(&mut self) -> Result<(), DriverError> {
        self.station.disable()
    }

    fn faults(&self) -> FaultSet {
        self.station.faults()
    }

    fn advance_time(&mut self, dt_ns: u64) {
        self.station.advance_time(dt_ns);
        let now = self.station.now_ns();
        while self.emulator.time_ns() + self.emulator.step_ns() <= now + self.emulator.step_ns() / 2 {
            self.emulator.step();
        }
    }
}
