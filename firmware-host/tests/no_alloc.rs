//! The driver's tick path allocates nothing: a counting global allocator watches
//! `read_state`, `write_command` and `faults` of the station over thousands of ticks
//! against the emulator, with garbage frames, drops and a motor fault. (The emulator's
//! own steps, outside the counted calls, may allocate: it is not the robot's RT path.
//! Reopening a bus after bus-off binds a socket and allocates; the arms are stopped by
//! then.)

use control::{JointCommand, Robot};
use firmware_host::driver::DriverConfig;
use firmware_host::emulator::lockstep::LockstepRig;
use firmware_host::emulator::{EmulatorSettings, Fault, ScheduledFault, Side};
use sim_twin::{ArmKind, Scene, Station, Twin};
use testkit::alloc::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn a_driver_tick_allocates_nothing() {
    let faults = vec![
        ScheduledFault { at_s: 0.5, fault: Fault::Garbage { per_s: 500.0 } },
        ScheduledFault { at_s: 1.0, fault: Fault::Drop { probability: 0.05 } },
        ScheduledFault { at_s: 2.0, fault: Fault::MotorError { arm: Side::Left, motor: 3, bits: 0x04 } },
    ];
    let settings = EmulatorSettings { faults, ..EmulatorSettings::default() };
    let dir = std::env::temp_dir().join(format!("fh-no-alloc-{}", std::process::id()));
    let twin = Twin::new(Scene::load("s1").unwrap(), Station::new(ArmKind::Piper).unwrap(), 0).unwrap();
    let mut rig = LockstepRig::new(twin, &dir, DriverConfig::default(), settings).unwrap();
    rig.startup(2_000_000_000).unwrap();
    let mut target = rig.read_state().unwrap().position;
    let mut total = 0;
    let mut saw_fault = false;
    for k in 0..1500 {
        target[1] = 0.3 * (k as f64 * 0.004).sin();
        let command = JointCommand::position(target);
        let ((state, faults), n) = counted(|| {
            let s = rig.station.read_state();
            let f = rig.station.faults();
            let _ = rig.station.write_command(&command);
            (s, f)
        });
        assert!(state.is_ok());
        saw_fault |= !faults.is_empty();
        total += n;
        rig.station.advance_time(2_000_000);
        rig.emulator.step();
    }
    assert!(saw_fault, "the motor fault must have been seen");
    assert!(rig.station.counters()[0].malformed > 0, "garbage must have been decoded");
    assert_eq!(total, 0, "allocations on the driver's tick path");
}
