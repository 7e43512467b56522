//! The same episode run directly on the twin and through the CAN path (driver, Piper
//! frames on the emulated bus, emulator, twin) ends in the same task outcome.

#[path = "../../sim-twin/tests/common/mod.rs"]
mod common;

use control::{JointCommand, Robot};
use firmware_host::driver::DriverConfig;
use firmware_host::emulator::EmulatorSettings;
use firmware_host::emulator::lockstep::LockstepRig;
use sim_twin::{ArmKind, Scene, Station, Twin, success};

/// How an episode ended: the task's outcome and where the source object came to rest
/// (world frame, m).
#[derive(Debug)]
struct Ending {
    success: bool,
    source_at: nalgebra::Vector3<f64>,
}

fn ending(twin: &Twin, task: &sim_twin::scene::TaskSpec) -> Ending {
    let source = twin.scene().object_index(&task.source).unwrap();
    Ending { success: success::check(twin, task).success, source_at: twin.object_pose(source).translation.vector }
}

/// Solves `task` by script on the twin directly; returns how it ended, where the source
/// started, and the targets of every physics step.
fn direct(
    scene: &str,
    task: &str,
    seed: u64,
    offset: [f64; 2],
) -> (Ending, nalgebra::Vector3<f64>, Vec<control::JointVector>) {
    let scene = Scene::load(scene).unwrap();
    let task = scene.task(task).unwrap().clone();
    let mut twin = Twin::new(scene, Station::new(ArmKind::Piper).unwrap(), seed).unwrap();
    let start = ending(&twin, &task).source_at;
    twin.log_commands();
    common::pick_and_place(&mut twin, &task, offset);
    (ending(&twin, &task), start, twin.take_command_log())
}

/// Replays `targets` through the driver and the emulator; returns how it ended and the
/// largest joint error between the two twins' arms at the end.
fn through_can(scene: &str, task: &str, seed: u64, targets: &[control::JointVector], name: &str) -> (Ending, f64) {
    let scene = Scene::load(scene).unwrap();
    let spec = scene.task(task).unwrap().clone();
    let twin = Twin::new(scene, Station::new(ArmKind::Piper).unwrap(), seed).unwrap();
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
    (ending(rig.emulator.twin(), &spec), error)
}

/// Resets the scripted episodes run from: a range, since the script re-grounds to each.
const SEEDS: [u64; 3] = [11, 12, 13];

#[test]
fn a_pick_and_place_succeeds_the_same_through_can() {
    for seed in SEEDS {
        let (ok, _, targets) = direct("s2", "S2-2", seed, [0.0, 0.0]);
        assert!(ok.success, "seed {seed}: the direct run must solve the task");
        let (via_can, error) = through_can("s2", "S2-2", seed, &targets, &format!("ok-{seed}"));
        assert!(via_can.success, "seed {seed}: direct: {ok:?}, through CAN: {via_can:?}");
        // Joint targets travel in 0.001 deg: the arms end where the direct run sent them.
        assert!(error < 0.005, "seed {seed}: final joint error {error} rad");
    }
}

#[test]
fn a_misplacement_fails_the_same_through_can() {
    for seed in SEEDS {
        let (ok, start, targets) = direct("s2", "S2-2", seed, [0.25, 0.0]);
        assert!(!ok.success, "seed {seed}: a drop 25 cm off the basket must fail");
        // The misplacement moved the object: a path that moves nothing would fail as well.
        assert!((ok.source_at - start).norm() > 0.1, "seed {seed}: the object stayed at {:?}", ok.source_at);
        let (via_can, error) = through_can("s2", "S2-2", seed, &targets, &format!("off-{seed}"));
        assert!(!via_can.success, "seed {seed}: through CAN: {via_can:?}");
        // The arms end where the direct run sent them, and the object moved through CAN
        // too. (Where a dropped object comes to rest is chaos: it may tumble off the
        // table, so its final position is not compared.)
        assert!(error < 0.005, "seed {seed}: final joint error {error} rad");
        assert!((via_can.source_at - start).norm() > 0.1, "seed {seed}: through CAN the object stayed put");
    }
}
