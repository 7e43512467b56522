//! The collision world agrees with the twin: the same link poses, contact where the
//! arm is in the table, clearance where it is free.

use control::{Arm, Robot};
use motion::collision::CollisionWorld;
use sim_twin::{ArmKind, Scene, Station, Twin};

fn twin() -> Twin {
    Twin::new(Scene::load("s1").unwrap(), Station::new(ArmKind::Piper).unwrap(), 0).unwrap()
}

#[test]
fn link_poses_are_the_twins() {
    let mut t = twin();
    let s = t.read_state().unwrap();
    let w = CollisionWorld::from_twin(&t);
    for arm in Arm::BOTH {
        let o = arm.offset();
        let q: [f64; 6] = s.position.0[o..o + 6].try_into().unwrap();
        let ours = w.link_poses(arm, &q, s.position[o + 6]);
        for (k, pose) in t.link_poses(arm).iter().enumerate().take(7) {
            let d = (pose.translation.vector - ours[k].translation.vector).norm();
            assert!(d < 2e-3, "{arm:?} link {k} is {d} m off");
        }
    }
    assert!(w.obstacles().iter().any(|o| o.name == "table"));
    assert!(w.obstacles().len() > t.scene().spec.objects.len());
}

#[test]
fn the_table_is_contact_and_the_air_is_clearance() {
    let t = twin();
    let w = CollisionWorld::from_twin(&t);
    let model = &t.station().model;
    let mount = t.station().mount(Arm::Left);
    // Sweep the shoulder and elbow: find one pose with the tool 3 cm into the table and
    // one with it 20 cm above everything.
    let (mut inside, mut above) = (None, None);
    for i in 0..=30 {
        for k in 0..=30 {
            let q = [0.0, i as f64 * 0.1, -(k as f64) * 0.1, 0.0, 0.0, 0.0];
            let z = (mount * model.forward_kinematics(&q, 1.0).tcp).translation.z;
            if z < -0.03 && inside.is_none() {
                inside = Some(q);
            }
            if z > 0.35 && above.is_none() {
                above = Some(q);
            }
        }
    }
    let (inside, above) = (inside.expect("a pose into the table"), above.expect("a pose in the air"));
    assert_eq!(w.clearance(Arm::Left, &inside, 1.0, &[]), 0.0);
    let free = w.clearance(Arm::Left, &above, 1.0, &[]);
    assert!(free > 0.02, "clearance {free} m up in the air");
    // A segment from the air into the table touches somewhere along the way.
    assert_eq!(w.segment_clearance(Arm::Left, &above, &inside, 1.0, &[], 0.02), 0.0);
    assert!(w.segment_clearance(Arm::Left, &above, &above, 1.0, &[], 0.02) > 0.02);
}

/// Drives `arm` in the twin from its home to `q` (rad), linearly over 2 s (1000 physics steps).
fn drive(t: &mut Twin, arm: Arm, q: &[f64; 6]) {
    let home = t.station().home;
    let mut to = home;
    to.0[arm.offset()..arm.offset() + 6].copy_from_slice(q);
    let steps = 1000;
    for k in 1..=steps {
        t.write_command(&control::JointCommand::position(home.lerp(&to, k as f64 / steps as f64))).unwrap();
        t.step();
    }
}

/// The left arm reaching out over the table, rad.
const LEFT_REACHING: [f64; 6] = [0.0, 1.4, -1.1, 0.0, 0.4, 0.0];

#[test]
fn the_other_arm_is_an_obstacle_where_the_twin_has_it() {
    let mut t = twin();
    let at_home = CollisionWorld::from_twin(&t);
    // The left arm reaches out over the table; the right arm's tool is put where the left
    // arm's wrist now is.
    drive(&mut t, Arm::Left, &LEFT_REACHING);
    let reached = CollisionWorld::from_twin(&t);
    let wrist = t.link_poses(Arm::Left)[5].translation.vector;
    assert!(wrist.z > 0.08, "the left wrist is up over the table: {wrist:?}");
    let model = &t.station().model;
    let mount = t.station().mount(Arm::Right);
    let mut best: Option<([f64; 6], f64)> = None;
    for a in -20..=20 {
        for b in 0..=30 {
            for c in 0..=30 {
                let q = [a as f64 * 0.08, b as f64 * 0.1, -(c as f64) * 0.1, 0.0, 0.0, 0.0];
                let d = ((mount * model.forward_kinematics(&q, 1.0).tcp).translation.vector - wrist).norm();
                if best.is_none_or(|(_, e)| d < e) {
                    best = Some((q, d));
                }
            }
        }
    }
    let (q, d) = best.unwrap();
    assert!(d < 0.03, "the right tool comes within {d} m of the left wrist");
    let scene: Vec<&str> = t.scene().spec.objects.iter().map(|o| o.name.as_str()).chain(["table"]).collect();
    assert_eq!(reached.clearance(Arm::Right, &q, 1.0, &scene), 0.0, "the right arm meets the left");
    assert!(!reached.is_free(Arm::Right, &q, 1.0, &scene, 0.0));
    let apart = at_home.clearance(Arm::Right, &q, 1.0, &scene);
    assert!(apart > 0.02, "with the left arm home the same pose clears it by {apart} m");
    // An arm is never its own obstacle.
    assert!(reached.clearance(Arm::Left, &LEFT_REACHING, 1.0, &scene) > 0.0);
}
