//! Each of the paper's 14 subtasks can be solved by scripted joint targets in the twin and its
//! success predicate fires; a deliberately wrong placement does not fire it.

mod common;

use sim_twin::{ArmKind, Scene, Station, Twin, success};

fn solve_task_in(scene: &str, id: &str, offset: [f64; 2]) -> (Twin, success::SuccessReport) {
    let scene = Scene::load(scene).unwrap();
    let task = scene.task(id).unwrap().clone();
    let mut twin = Twin::new(scene, Station::new(ArmKind::Piper).unwrap(), 11).unwrap();
    let before = success::check(&twin, &task);
    assert!(!before.success, "{id} must not start solved");
    common::pick_and_place(&mut twin, &task, offset);
    let report = success::check(&twin, &task);
    (twin, report)
}

fn solve_task(scene: &str, id: &str, offset: [f64; 2]) -> success::SuccessReport {
    solve_task_in(scene, id, offset).1
}

macro_rules! subtask {
    ($name:ident, $scene:literal, $id:literal) => {
        #[test]
        fn $name() {
            let report = solve_task($scene, $id, [0.0, 0.0]);
            assert!(report.success, "{}: {} ({:?})", $id, report.reason, report.source_in_target);
        }
    };
}

subtask!(s1_1_glasses_on_the_stand, "s1", "S1-1");
subtask!(s1_2_red_marker_in_the_green_cup, "s1", "S1-2");
subtask!(s1_3_yellow_marker_in_the_basket, "s1", "S1-3");
subtask!(s1_4_mouse_on_the_mouse_pad, "s1", "S1-4");
subtask!(s1_5_red_pen_in_the_green_box, "s1", "S1-5");
subtask!(s1_6_black_pen_in_the_pen_holder, "s1", "S1-6");
subtask!(s2_1_bowl_on_the_plate, "s2", "S2-1");
subtask!(s2_2_carrot_in_the_basket, "s2", "S2-2");
subtask!(s2_3_eggplant_in_the_basket, "s2", "S2-3");
subtask!(s2_4_chili_in_the_basket, "s2", "S2-4");
subtask!(s3_1_bottle_on_the_shelf, "s3", "S3-1");
subtask!(s3_2_pencil_case_in_the_metal_box, "s3", "S3-2");
subtask!(s3_3_snack_bag_on_the_shelf, "s3", "S3-3");
subtask!(s3_4_candy_wrapper_in_the_can, "s3", "S3-4");

#[test]
fn a_wrong_placement_does_not_fire_the_predicate_and_the_released_object_falls() {
    // The marker is let go above the table, 15 cm beside the cup.
    let (twin, report) = solve_task_in("s1", "S1-2", [-0.15, 0.0]);
    assert!(!report.success, "{:?}", report);
    let marker = twin.scene().object_index("red_cap_marker").unwrap();
    assert!(twin.object_touches_table(marker), "the marker fell to the table");
    assert!(twin.object_pose(marker).translation.vector.z < 0.02);
}

#[test]
fn an_object_off_the_table_is_reported_as_fallen_not_as_moving() {
    let mut scene = Scene::load("s1").unwrap();
    let task = scene.task("S1-4").unwrap().clone();
    // The mouse starts 20 cm beyond the table's side edge (y = 0.6 m).
    let mouse = scene.object_index(&task.source).unwrap();
    scene.spec.objects[mouse].pose.xyz[1] = 0.8;
    let mut twin = Twin::new(scene, Station::new(ArmKind::Piper).unwrap(), 11).unwrap();
    for _ in 0..250 {
        twin.step();
    }
    let report = success::check(&twin, &task);
    assert!(!report.success);
    assert_eq!(report.reason, "the mouse fell off the table", "{report:?}");
}

/// The station with one stabilization pass per physics step.
fn settling_station() -> Station {
    let mut station = Station::new(ArmKind::Piper).unwrap();
    station.stabilization_iterations = 1;
    station
}

#[test]
fn with_a_stabilization_pass_a_standing_bottle_comes_to_rest_on_the_table() {
    // Without one it rocks at 2-5 cm/s for ever (`Station::stabilization_iterations`).
    for seed in 0..6 {
        let mut twin = Twin::new(Scene::load("s3").unwrap(), settling_station(), seed).unwrap();
        let bottle = twin.scene().object_index("soda_bottle").unwrap();
        for _ in 0..500 {
            twin.step();
        }
        let v = twin.object_velocity(bottle).norm();
        assert!(v < 1e-3, "seed {seed}: the bottle moves at {v:.4} m/s after 1 s");
    }
}

#[test]
fn with_a_stabilization_pass_a_bottle_on_the_shelf_stands_still_and_counts() {
    let mut scene = Scene::load("s3").unwrap();
    let task = scene.task("S3-1").unwrap().clone();
    let bottle = scene.object_index(&task.source).unwrap();
    // On the shelf's top (0.1 m), 1.5 cm inside its front edge.
    scene.spec.objects[bottle].pose.xyz = [0.425, 0.2, 0.1];
    let mut twin = Twin::new(scene, settling_station(), 11).unwrap();
    for _ in 0..1000 {
        twin.step();
    }
    let report = success::check(&twin, &task);
    assert!(report.success, "{} ({:?})", report.reason, report.source_in_target);
    assert!(twin.object_velocity(bottle).norm() < 1e-3, "still moving at {:?}", twin.object_velocity(bottle));
}
