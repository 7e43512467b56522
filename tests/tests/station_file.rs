//! A lab's station file (mounts 10 cm further apart than the default and each turned
//! 5 degrees inwards): the twin, the motion planner, the emulator and the robot process
//! (`[station] file` of `firmware-host run`: the frames of its log and live view), each
//! reading the file its own way, place every tool frame within 1e-6 m of one another;
//! the robot process narrows its loop's limits to the file's; the twin's simulated links
//! follow within the physics' tolerance; and `collect` makes accepted demonstrations on
//! it.

use std::sync::atomic::AtomicBool;

use control::{Arm, Robot};
use sim_twin::{Scene, Station, Twin};

const STATION: &str = "arm = \"piper\"\n\
    [mounts.left]\nposition_m = [0.0, 0.35, 0.0]\nrpy_deg = [0.0, 0.0, -5.0]\n\
    [mounts.right]\nposition_m = [0.0, -0.35, 0.0]\nrpy_deg = [0.0, 0.0, 5.0]\n";

/// Joint configurations to compare at (rad), within the Piper's ranges.
const POSES: [[f64; 6]; 3] = [[0.0; 6], [0.3, 0.8, -0.9, 0.2, 0.4, -0.3], [-0.5, 1.2, -1.5, -0.4, -0.6, 0.8]];

/// The tool frame (the last link) of `arm` at `q` composed from the frame transforms the
/// robot process publishes (`/tf` of its log and live view), world frame.
fn published_tool(station: &Station, arm: Arm, q: &[f64; 6]) -> nalgebra::Isometry3<f64> {
    let mut v = station.home;
    v.0[arm.offset()..arm.offset() + 6].copy_from_slice(q);
    v.0[arm.offset() + 6] = 0.5;
    let mut poses = std::collections::BTreeMap::from([("world".to_string(), nalgebra::Isometry3::identity())]);
    for t in station.frame_transforms(&v) {
        let pose = poses[&t.parent] * t.isometry();
        poses.insert(t.child, pose);
    }
    poses[&sim_twin::station::description::frame(arm, &station.model.links.last().unwrap().name)]
}

/// The tool frame (the last link) of `arm` at `q` by a station's own kinematics, world frame.
fn tool(station: &Station, arm: Arm, q: &[f64; 6]) -> nalgebra::Isometry3<f64> {
    station.mount(arm) * *station.model.forward_kinematics(q, 0.5).links.last().unwrap()
}

#[test]
fn the_twin_the_planner_and_the_emulator_read_one_station_alike() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("station.toml");
    std::fs::write(&file, STATION).unwrap();
    let station = Station::load(&file).unwrap();
    let default = Station::new(sim_twin::ArmKind::Piper).unwrap();
    let twin = Twin::new(Scene::load("s1").unwrap(), station.clone(), 0).unwrap();
    let planner = motion::collision::CollisionWorld::from_twin(&twin);
    let emulate = format!("[bus]\ntransport = \"emulated\"\n[twin]\nscene = \"s1\"\nstation = {file:?}\n");
    let config =
        firmware_host::config::EmulateConfig::from_toml_str(&emulate, std::path::Path::new("emulate.toml")).unwrap();
    let emulated = config.twin.station().unwrap();
    let run = format!("[bus]\ntransport = \"emulated\"\n[station]\nfile = {file:?}\n");
    let run = firmware_host::config::RunConfig::from_toml_str(&run, std::path::Path::new("run.toml")).unwrap();
    let robot = run.station().unwrap();
    for arm in [Arm::Left, Arm::Right] {
        for q in &POSES {
            let reference = tool(twin.station(), arm, q);
            let by_planner = *planner.link_poses(arm, q, 0.5).last().unwrap();
            let by_emulator = tool(&emulated, arm, q);
            let by_robot = published_tool(&robot, arm, q);
            for (who, pose) in [("planner", by_planner), ("emulator", by_emulator), ("robot process", by_robot)] {
                let d = (pose.translation.vector - reference.translation.vector).norm();
                let r = pose.rotation.angle_to(&reference.rotation);
                assert!(d < 1e-6 && r < 1e-6, "{arm:?} at {q:?}: the {who} is {d:e} m / {r:e} rad off the twin");
            }
            // And the file did move the arms: the default layout puts the tool elsewhere.
            let moved = (tool(&default, arm, q).translation.vector - reference.translation.vector).norm();
            assert!(moved > 0.02, "{arm:?} at {q:?}: only {moved} m from the default station's tool");
        }
    }
    // The robot process's loop limits are narrowed to the file's joint ranges, and a
    // station of arms its drivers do not speak is refused.
    let file = dir.path().join("narrowed.toml");
    std::fs::write(&file, format!("{STATION}[joint_limits]\nelbow = [-2.0, 0.0]\nshoulder = [0.0, 2.5]\n")).unwrap();
    let config = format!("[bus]\ntransport = \"emulated\"\n[station]\nfile = {file:?}\n");
    let config = firmware_host::config::RunConfig::from_toml_str(&config, std::path::Path::new("run.toml")).unwrap();
    let settings = config.loop_settings(&config.station().unwrap()).unwrap();
    for arm in [Arm::Left, Arm::Right] {
        let elbow = settings.limits.joint(arm.offset() + 2);
        assert_eq!((elbow.min, elbow.max), (-2.0, 0.0), "{arm:?}");
        assert_eq!(settings.limits.joint(arm.offset() + 1).max, 2.5, "{arm:?}");
        assert_eq!(settings.limits.joint(arm.offset()).max, 2.618, "the waist keeps the loop's own range");
    }
    std::fs::write(&file, "arm = \"vx300s\"\n").unwrap();
    let vx_run = format!("[bus]\ntransport = \"emulated\"\n[station]\nfile = {file:?}\n");
    let e = firmware_host::config::RunConfig::from_toml_str(&vx_run, std::path::Path::new("run.toml")).unwrap_err();
    assert!(e.to_string().contains("drives AgileX Piper arms"), "{e}");
    // An emulator told another arm model than the file's is refused, naming both.
    let vx = emulate.replace("[twin]\n", "[twin]\narm = \"vx300s\"\n");
    let config = firmware_host::config::EmulateConfig::from_toml_str(&vx, std::path::Path::new("e.toml")).unwrap();
    let e = config.twin.station().unwrap_err().to_string();
    assert!(e.contains("vx300s") && e.contains("piper"), "{e}");
}

#[test]
fn the_twins_links_follow_the_moved_mounts() {
    let station = Station::from_toml_str(STATION, std::path::Path::new("station.toml")).unwrap();
    let mut twin = Twin::new(Scene::load("s1").unwrap(), station, 0).unwrap();
    twin.enable().unwrap();
    let mut target = twin.station().home;
    target.0[..6].copy_from_slice(&POSES[1]);
    target.0[7..13].copy_from_slice(&POSES[2]);
    for _ in 0..1500 {
        twin.write_command(&control::JointCommand::position(target)).unwrap();
        twin.step();
    }
    let s = twin.measured_state();
    for arm in [Arm::Left, Arm::Right] {
        let o = arm.offset();
        let q: [f64; 6] = s.position.0[o..o + 6].try_into().unwrap();
        let fk = twin.station().model.forward_kinematics(&q, s.position[o + 6]);
        for (k, pose) in twin.link_poses(arm).iter().enumerate().take(7) {
            let d = (pose.translation.vector - (twin.station().mount(arm) * fk.links[k]).translation.vector).norm();
            assert!(d < 2e-3, "{arm:?} link {k} is {d} m off the model");
        }
    }
}

#[test]
fn collect_makes_accepted_demonstrations_on_the_station() {
    let dir = tempfile::tempdir().unwrap();
    let station = Station::from_toml_str(STATION, std::path::Path::new("station.toml")).unwrap();
    let options = rsi::collect::run::CollectOptions {
        arm: station.kind,
        station: Some(station),
        task: Some("S1-1".into()),
        threads: 2,
        image_size: 16,
        ..rsi::collect::run::CollectOptions::new(dir.path().join("demos"), 2)
    };
    let report = rsi::collect::run::collect(Scene::load("s1").unwrap(), &options, &AtomicBool::new(false)).unwrap();
    assert_eq!(report.episodes, 2, "{:?}", report.tasks);
}

/// `embodirsi sim --station` runs the twin on the file's layout: the shipped default file
/// gives the default run bit for bit, the moved mounts another one.
#[test]
fn sim_runs_on_the_station_file() {
    let hash = |station: &Station| {
        let run = rsi::sim_run::SimRun {
            station,
            seed: 0,
            seconds: 1.0,
            motion: rsi::sim_run::Motion::Sway,
            record: None,
            mcap: None,
            live: None,
            policy: None,
        };
        rsi::sim_run::run(Scene::load("s1").unwrap(), &run, &AtomicBool::new(false)).unwrap().state_hash
    };
    let default = Station::new(sim_twin::ArmKind::Piper).unwrap();
    let shipped =
        Station::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-twin/stations/cobot_magic.toml"))
            .unwrap();
    let moved = Station::from_toml_str(STATION, std::path::Path::new("station.toml")).unwrap();
    assert_eq!(hash(&shipped), hash(&default));
    assert_ne!(hash(&moved), hash(&default));
}
