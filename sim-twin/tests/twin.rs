//! The twin as a robot: determinism, snapshots, gravity, and the robot interface.

use control::{Arm, JointCommand, Robot};
use sim_twin::physics::arm::ArmDrive;
use sim_twin::{ArmKind, Scene, Station, Twin};

fn twin(scene: &str, seed: u64) -> Twin {
    Twin::new(Scene::load(scene).unwrap(), Station::new(ArmKind::Piper).unwrap(), seed).unwrap()
}

/// Drives both arms through a fixed motion for `steps` physics steps.
fn drive(twin: &mut Twin, steps: usize) {
    let home = twin.station().home;
    for k in 0..steps {
        let mut target = home;
        let t = k as f64 * 0.002;
        target[1] = 0.8 + 0.4 * (t * 2.0).sin();
        target[2] = -0.8 - 0.3 * (t * 1.5).sin();
        target[8] = 0.9;
        target[9] = -0.9 + 0.2 * t.sin();
        target[6] = 0.5 + 0.5 * (t * 3.0).cos();
        twin.write_command(&JointCommand::position(target)).unwrap();
        twin.advance_time(2_000_000);
    }
}

#[test]
fn two_runs_with_one_seed_give_equal_state_hashes() {
    let mut a = twin("s1", 5);
    let mut b = twin("s1", 5);
    assert_eq!(a.state_hash(), b.state_hash());
    drive(&mut a, 1500);
    drive(&mut b, 1500);
    assert_eq!(a.state_hash(), b.state_hash());
    assert_eq!(a.read_state().unwrap(), b.read_state().unwrap());
    let c = twin("s1", 6);
    assert_ne!(twin("s1", 5).state_hash(), c.state_hash(), "another seed, another reset");
}

#[test]
fn snapshot_and_restore_round_trip_exactly() {
    let mut t = twin("s2", 3);
    drive(&mut t, 300);
    let snap = t.snapshot();
    let at_snapshot = t.state_hash();
    drive(&mut t, 700);
    let continued = t.state_hash();
    let continued_state = t.read_state().unwrap();
    // Probe something else, then come back: the simulation continues as if never probed.
    t.restore(&snap);
    assert_eq!(t.state_hash(), at_snapshot);
    drive(&mut t, 700);
    assert_eq!(t.state_hash(), continued);
    assert_eq!(t.read_state().unwrap(), continued_state);
}

#[test]
fn the_arms_follow_commands_through_the_robot_interface() {
    for drive_kind in [ArmDrive::Servo, ArmDrive::Motors] {
        let mut station = Station::new(ArmKind::Piper).unwrap();
        station.drive = drive_kind;
        let mut t = Twin::new(Scene::load("s3").unwrap(), station, 2).unwrap();
        let mut target = t.station().home;
        target[1] = 1.0;
        target[2] = -1.0;
        target[4] = 0.4;
        target[6] = 0.2;
        target[7 + 1] = 0.6;
        t.write_command(&JointCommand::position(target)).unwrap();
        for _ in 0..1500 {
            t.advance_time(2_000_000);
        }
        let s = t.read_state().unwrap();
        for j in [1, 2, 4, 8] {
            assert!(
                (s.position[j] - target[j]).abs() < 0.02,
                "{drive_kind:?} joint {j}: {} vs {}",
                s.position[j],
                target[j]
            );
        }
        assert!((s.position[6] - 0.2).abs() < 0.05, "{drive_kind:?} gripper {}", s.position[6]);
        assert!(s.velocity.0.iter().all(|v| v.abs() < 0.05), "{drive_kind:?} at rest");
        assert_eq!(s.time_ns, 3_000_000_000);
        // The tool frame of the model matches the twin's own link poses.
        let links = t.link_poses(Arm::Left);
        let q: [f64; 6] = s.position.0[..6].try_into().unwrap();
        let fk = t.station().model.forward_kinematics(&q, s.position[6]);
        for (k, pose) in links.iter().enumerate().take(7) {
            let d = (pose.translation.vector - (t.station().mount(Arm::Left) * fk.links[k]).translation.vector).norm();
            assert!(d < 2e-3, "{drive_kind:?} link {k} is {d} m off the model");
        }
    }
}

#[test]
fn a_disabled_twin_refuses_commands() {
    let mut t = twin("s1", 1);
    t.disable().unwrap();
    assert!(t.write_command(&JointCommand::position(t.station().home)).is_err());
    t.enable().unwrap();
    assert!(t.write_command(&JointCommand::position(t.station().home)).is_ok());
}

#[test]
fn pens_and_markers_left_alone_stay_where_they_are() {
    // This reset once set the black pen rolling by itself (the exact capsule is in
    // neutral balance): 6 cm in 3 s. Every lying capsule of S1 and S2 must stay put.
    for (scene, seed) in [("s1", 10_866_293_598_263_969_160u64), ("s1", 3), ("s2", 7)] {
        let mut t = twin(scene, seed);
        let capsules: Vec<usize> = (0..t.scene().spec.objects.len())
            .filter(|i| matches!(t.scene().spec.objects[*i].shape, sim_twin::scene::ShapeSpec::Capsule { .. }))
            .collect();
        let before: Vec<_> = capsules.iter().map(|i| t.object_pose(*i)).collect();
        let home = t.station().home;
        for _ in 0..1500 {
            t.write_command(&JointCommand::position(home)).unwrap();
            t.step();
        }
        for (i, b) in capsules.iter().zip(&before) {
            let moved = (t.object_pose(*i).translation.vector - b.translation.vector).norm();
            let turned = t.object_pose(*i).rotation.angle_to(&b.rotation);
            let name = &t.scene().spec.objects[*i].name;
            assert!(
                moved < 0.002 && turned < 0.02,
                "{scene} seed {seed}: the {name} moved {moved:.4} m, turned {turned:.3} rad"
            );
        }
    }
}

/// Between trials the objects go back to a seeded draw, as a fresh twin of that seed
/// places them, wherever a trial left them; the arms stay where they are.
#[test]
fn reset_objects_places_the_draw_of_a_fresh_twin() {
    let mut used = twin("s1", 1);
    drive(&mut used, 300);
    let moved = used.object_pose(0) * nalgebra::Translation3::new(0.05, 0.02, 0.0);
    used.place_object(0, &moved);
    let arms_before = used.measured_state().position;
    let seed = sim_twin::reset_sampler::eval_seed(0, "S1-1", 2);
    let offsets = used.reset_objects(seed).unwrap().offsets();
    let fresh = twin("s1", seed);
    assert_eq!(offsets, fresh.reset_sample().offsets());
    for i in 0..used.scene().spec.objects.len() {
        let d = (used.object_pose(i).translation.vector - fresh.object_pose(i).translation.vector).norm();
        // A fresh twin lets its objects settle onto the table for a moment.
        assert!(d < 2e-3, "object {i} is {d} m from the fresh draw");
        assert_eq!(used.object_velocity(i).norm(), 0.0);
    }
    assert_eq!(used.measured_state().position, arms_before);
}
