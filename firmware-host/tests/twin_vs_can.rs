//! The same episode run directly on the twin and through the CAN path (driver, Piper
//! frames on the emulated bus, emulator, twin) ends in the same task outcome.

#[path = "../../sim-twin/tests/common/mod.rs"]
mod common;

use control::{JointCommand, Robot};
use firmware_host::driver::DriverConfig;
use firmware_host::emulator::EmulatorSettings;
use firmware_host::emulator::lockstep::LockstepRig;
use sim_twin::{ArmKind, Scene, Station, Twin, success};

/// Solves `task` by script on the twin directly; returns the outcome and the targets of
/// every physics step.
fn direct(scene: &str, task: &str, offset: [f64; 2]) -> (bool, Vec<control::JointVector>) {
    let scene = Scene::load(scene).unwrap();
    let task = scene.task(task).unwrap().clone();
    let mut twin = Twin::new(scene, Station::new(ArmKind::Piper).unwrap(), 11).unwrap();
    twin.log_commands();
    common::pick_and_place(&mut twin, &task, offset);
    (success::check(&twin, &task).success, twin.take_command_log())
}

/// Replays `targets` through the driver and the emulator; returns the outcome and the
/// largest joint error between the two twins' arms at the end.
fn through_can(scene: &str, task: &str, targets: &[control::JointVector], name: &str) -> (bool, f64) {
    let scene = Scene::load(scene).unwrap();
    let spec = scene.task(task).unwrap().clone();
    let twin = Twin::new(scene, Station::new(ArmKind::Piper).unwrap(), 11).unwrap();
    let dir = std::env::temp_dir().join(format!("fh-twin-vs-can-{name}-{}", std::process::id()));
    let mut rig = LockstepRig::new(twin, &dir, DriverConfig::default(), EmulatorSettings::default()).unwrap();
    rig.startup(2_000_000_000).unwrap();
    let step = rig.emulator.step_ns();
    for t in targets {
        rig.write_command(&JointCommand::position(*t)).unwrap();
        rig.advance_time(step);
        rig.read_state().unwrap();
    }
    let last = targets.last().unwrap();
    let s = rig.read_state().unwrap();
    let error = (0..14).filter(|j| j % 7 != 6).map(|j| (s.position[j] - last[j]).abs()).fold(0.0, f64::max);
    assert!(rig.station.faults().is_empty(), "{}", rig.station.faults());
    (success::check(rig.emulator.twin(), &spec).success, error)
}

#[test]
fn a_pick_and_place_succeeds_the_same_through_can() {
    let (ok, targets) = direct("s2", "S2-2", [0.0, 0.0]);
    assert!(ok, "the direct run must solve the task");
    let (via_can, error) = through_can("s2", "S2-2", &targets, "ok");
    assert_eq!(via_can, ok, "direct: {ok}, through CAN: {via_can}");
    // Joint targets travel in 0.001 deg: the arms end where the direct run sent them.
    assert!(error < 0.005, "final joint error {error} rad");
}

#[test]
fn a_misplacement_fails_the_same_through_can() {
    let (ok, targets) = direct("s2", "S2-2", [0.25, 0.0]);
    assert!(!ok, "a drop 25 cm off the basket must fail");
    let (via_can, _) = through_can("s2", "S2-2", &targets, "off");
    assert_eq!(via_can, ok);
}
