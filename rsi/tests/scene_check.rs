//! A lab's scene from a reconstruction manifest and a short task list, checked by `scene
//! check` subtask by subtask (a task put out of reach on purpose is named, with why), and
//! collected: the subtask that checks out makes accepted demonstrations.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::AtomicBool;

use rsi::scene_check::{CheckOptions, check};
use sim_twin::{Scene, Station};

/// The desk scan's subtasks: D-2 doable, D-4 made impossible by the test (its bottle is
/// moved to the table's far edge, beyond both arms' reach).
const TASKS: &str = r#"
[[tasks]]
id = "D-2"
instruction = "Put the phone on the notebook."
source = "phone"
target = "notebook"
relation = "on_top_of"

[[tasks]]
id = "D-4"
instruction = "Put the bottle on the laptop."
source = "bottle"
target = "laptop"
relation = "on_top_of"

[[reset_groups]]
name = "phone"
members = ["phone"]
x = [-0.01, 0.01]
y = [-0.01, 0.01]
"#;

fn options(out: Option<&Path>) -> CheckOptions {
    CheckOptions { attempts: 2, seed: 0, image_size: 32, out: out.map(Path::to_path_buf), threads: 2 }
}

#[test]
fn a_scene_from_a_manifest_and_a_task_list_is_checked_and_collected() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-twin/assets/real2sim/desk_scan/manifest.json");
    let loaded = sim_twin::real2sim::LoadedManifest::load(&manifest).unwrap();
    let (rectified, _) = sim_twin::real2sim::rectify(&loaded).unwrap();
    let mut spec = sim_twin::real2sim::to_scene(&rectified, manifest.parent().unwrap());
    let tasks = dir.path().join("tasks.toml");
    std::fs::write(&tasks, TASKS).unwrap();
    sim_twin::real2sim::TaskList::load(&tasks).unwrap().apply(&mut spec);
    let bottle = spec.objects.iter_mut().find(|o| o.name == "bottle").unwrap();
    bottle.pose.xyz[0] = 0.72;
    let file = dir.path().join("desk.toml");
    std::fs::write(&file, toml::to_string(&spec).unwrap()).unwrap();
    let scene = Scene::load(&file.display().to_string()).unwrap();
    let station = Station::new(sim_twin::ArmKind::Piper).unwrap();

    let views = dir.path().join("views");
    let report = check(scene.clone(), station.clone(), &options(Some(&views))).unwrap();
    assert!(!report.ok());
    let by_id: BTreeMap<&str, _> = report.subtasks.iter().map(|s| (s.task.as_str(), s)).collect();
    assert!(by_id["D-2"].ok(), "{}", report.table());
    let far = by_id["D-4"];
    assert!(!far.ok() && far.first_rejection.as_deref().unwrap().contains("neither arm reaches"), "{}", report.table());
    assert!(report.table().contains("make none: D-4"), "{}", report.table());
    for camera in ["cam_high", "cam_left_wrist", "cam_right_wrist"] {
        let png = std::fs::read(views.join(format!("{camera}.png"))).unwrap();
        assert!(png.starts_with(b"\x89PNG"), "{camera}");
    }

    let collect = rsi::collect::run::CollectOptions {
        task: Some("D-2".into()),
        threads: 2,
        image_size: 16,
        ..rsi::collect::run::CollectOptions::new(dir.path().join("demos"), 1)
    };
    // The scene with D-2 alone: the collection compiles every subtask it is given.
    let mut doable = scene;
    doable.spec.tasks.retain(|t| t.id == "D-2");
    let r = rsi::collect::run::collect(doable, &collect, &AtomicBool::new(false)).unwrap();
    assert_eq!(r.episodes, 1, "{:?}", r.tasks);
}

/// S1 with its first subtask and WIDE-1, which moves a crate wider than the jaws open.
fn with_a_wide_crate() -> Scene {
    let mut scene = Scene::load("s1").unwrap();
    let mut crate_ = scene.spec.objects.iter().find(|o| o.name == "mouse").unwrap().clone();
    crate_.name = "wide_crate".into();
    crate_.shape = sim_twin::scene::ShapeSpec::Box { size: [0.16, 0.16, 0.08] };
    crate_.pose.xyz = [0.3, 0.0, 0.0];
    scene.spec.objects.push(crate_);
    let mut task = scene.spec.tasks[0].clone();
    (task.id, task.source) = ("WIDE-1".into(), "wide_crate".into());
    scene.spec.tasks = vec![scene.spec.tasks[0].clone(), task];
    scene
}

#[test]
fn a_subtask_that_plans_but_finds_no_grasp_says_so() {
    let scene = with_a_wide_crate();
    let report = check(scene, Station::new(sim_twin::ArmKind::Piper).unwrap(), &options(None)).unwrap();
    let wide = report.subtasks.iter().find(|s| s.task == "WIDE-1").unwrap();
    assert_eq!((wide.accepted, wide.attempts), (0, 2), "{}", report.table());
    assert!(wide.first_rejection.as_deref().unwrap().starts_with("planning: WIDE-1: no grasp"), "{}", report.table());
    assert!(report.subtasks[0].ok(), "{}", report.table());
}

#[test]
fn the_scene_setup_records_name_the_arm_the_graspless_subtask_and_each_view() {
    let scene = with_a_wide_crate();
    let station = Station::new(sim_twin::ArmKind::Piper).unwrap();

    let settings = control::LoopConfig::default().validate().unwrap();
    let config = rsi::scene_setup::config(&scene, &station, &settings).unwrap();
    let ids: Vec<&str> = config.tasks.iter().map(|t| t.task.as_str()).collect();
    assert_eq!(ids, [scene.spec.tasks[0].id.as_str(), "WIDE-1"]);
    assert_eq!(config.tasks[1].source, "wide_crate");
    assert_eq!(config.reset_groups.len(), scene.spec.reset_groups.len());

    let grasps = rsi::scene_setup::grasps(&scene, &station, &settings).unwrap();
    assert_eq!(grasps.graspless(), ["WIDE-1"], "{grasps:?}");
    let wide = &grasps.tasks[1];
    // Too wide for the jaws: no candidate to screen (every one made would be counted).
    assert_eq!((wide.candidates, wide.rejected.values().sum::<usize>()), (0, 0), "{wide:?}");
    let first = &grasps.tasks[0];
    assert!(!first.passed.is_empty() && first.passed.windows(2).all(|w| w[0].quality >= w[1].quality), "{first:?}");

    let dir = tempfile::tempdir().unwrap();
    let capture = rsi::scene_setup::capture(&scene, &station, 32, dir.path()).unwrap();
    let names: Vec<&str> = capture.cameras.iter().map(|c| c.camera.as_str()).collect();
    assert_eq!(names, ["cam_high", "cam_left_wrist", "cam_right_wrist"]);
    for c in &capture.cameras {
        let png = std::fs::read(dir.path().join(&c.file)).unwrap();
        assert!(png.starts_with(b"\x89PNG") && (c.width, c.height) == (32, 32), "{c:?}");
    }
    assert_eq!(capture.cameras[1].mount, "left_wrist");
}
