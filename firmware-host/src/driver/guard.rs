//! The drives, once enabled, are disabled on every way out of a run: a normal end, an
//! error returned with `?`, a panic. [`DriveGuard`] owns that promise.
//!
//! A normal end first brings the arms to rest through the control loop (the controlled
//! stop, `session::brake_to_rest`) and then calls [`DriveGuard::disable`]. On any other
//! way out the loop may be gone, so the guard's drop holds the arms where they are
//! measured (the drives brake to that position) for [`HOLD_BEFORE_DISABLE`], then
//! disables them: an arm disabled while moving would fall.

use std::time::Duration;

use control::{JointCommand, Robot};

/// How long the drop holds the measured pose before disabling.
pub const HOLD_BEFORE_DISABLE: Duration = Duration::from_millis(300);
/// Interval of the hold's commands.
const HOLD_PERIOD: Duration = Duration::from_millis(2);

/// Enabled drives of `R`; see the module doc.
pub struct DriveGuard<'r, R: Robot> {
    robot: &'r mut R,
    /// Set by [`DriveGuard::disable`]: the drop has nothing left to do.
    disabled: bool,
}

impl<'r, R: Robot> DriveGuard<'r, R> {
    /// Takes charge of `robot`, whose drives are enabled (or being enabled).
    pub fn new(robot: &'r mut R) -> Self {
        DriveGuard { robot, disabled: false }
    }

    /// The robot, to run the loop on.
    pub fn robot(&mut self) -> &mut R {
        self.robot
    }

    /// The normal end, after the controlled stop: disables the drives now.
    pub fn disable(mut self) -> Result<(), R::Error> {
        self.disabled = true;
        self.robot.disable()
    }
}

impl<R: Robot> Drop for DriveGuard<'_, R> {
    fn drop(&mut self) {
        if self.disabled {
            return;
        }
        let robot = &mut *self.robot;
        if let Ok(state) = robot.read_state() {
            let hold = JointCommand::position(state.position);
            let mut held = Duration::ZERO;
            while held < HOLD_BEFORE_DISABLE {
                let _ = robot.write_command(&hold);
                std::thread::sleep(HOLD_PERIOD);
                let _ = robot.read_state();
                held += HOLD_PERIOD;
            }
        }
        let _ = robot.disable();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::{IdealRobot, JointVector};

    /// Counts disables of an ideal robot.
    struct Counted {
        robot: IdealRobot,
        disables: u32,
        holds: u32,
    }

    impl Robot for Counted {
        type Error = <IdealRobot as Robot>::Error;
        fn read_state(&mut self) -> Result<control::RobotState, Self::Error> {
            self.robot.read_state()
        }
        fn write_command(&mut self, command: &JointCommand) -> Result<(), Self::Error> {
            self.holds += 1;
            self.robot.write_command(command)
        }
        fn enable(&mut self) -> Result<(), Self::Error> {
            self.robot.enable()
        }
        fn disable(&mut self) -> Result<(), Self::Error> {
            self.disables += 1;
            self.robot.disable()
        }
        fn faults(&self) -> control::FaultSet {
            self.robot.faults()
        }
        fn advance_time(&mut self, dt_ns: u64) {
            self.robot.advance_time(dt_ns)
        }
    }

    fn counted() -> Counted {
        Counted { robot: IdealRobot::new(JointVector::splat(0.2)), disables: 0, holds: 0 }
    }

    #[test]
    fn every_way_out_disables_the_drives_once() {
        // An error returned with `?` while the guard is alive.
        fn fails(r: &mut Counted) -> Result<(), String> {
            let _guard = DriveGuard::new(r);
            Err::<(), String>("the MCAP path is not writable".into())?;
            Ok(())
        }
        let mut r = counted();
        assert!(fails(&mut r).is_err());
        assert_eq!(r.disables, 1);
        assert!(r.holds > 0, "the pose was held before disabling");
        // A panic.
        let mut r = counted();
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let _guard = DriveGuard::new(&mut r);
            panic!("a bug");
        }));
        assert!(caught.is_err());
        assert_eq!(r.disables, 1);
        // The normal end: disabled by `disable`, not again by the drop.
        let mut r = counted();
        DriveGuard::new(&mut r).disable().unwrap();
        assert_eq!((r.disables, r.holds), (1, 0));
    }
}
