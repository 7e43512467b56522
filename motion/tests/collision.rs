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
