//! Planned paths never collide (checked densely, independently of the planner), are
//! reproducible from the seed, and their timing keeps the joint limits.

use control::Arm;
use motion::collision::CollisionWorld;
use motion::planner::{PlannerOptions, plan, time_parameterize};
use sim_twin::{ArmKind, Scene, Station, Twin};

type Q = [f64; 6];

/// Two free configurations, the tool low over the table, whose straight joint-space
/// segment hits something.
fn blocked_pair(w: &CollisionWorld, twin: &Twin) -> (Q, Q) {
    let (model, mount) = (&twin.station().model, twin.station().mount(Arm::Left));
    let low = |q: &Q| (mount * model.forward_kinematics(q, 1.0).tcp).translation.z < 0.15;
    let free = |q: &Q| low(q) && w.clearance(Arm::Left, q, 1.0, &[]) > 0.02;
    let ranges = w.joint_ranges();
    // A fixed pseudo-random sweep of the joint ranges (splitmix64).
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut unit = || {
        x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut candidates = Vec::new();
    for _ in 0..3000 {
        let q: Q = std::array::from_fn(|j| ranges[j].0 + unit() * (ranges[j].1 - ranges[j].0));
        if free(&q) {
            candidates.push(q);
        }
        if candidates.len() >= 16 {
            break;
        }
    }
    for (i, a) in candidates.iter().enumerate() {
        for b in &candidates[i + 1..] {
            if w.segment_clearance(Arm::Left, a, b, 1.0, &[], 0.05) == 0.0 {
                return (*a, *b);
            }
        }
    }
    panic!("no blocked pair among {} free configurations", candidates.len());
}

#[test]
fn a_planned_path_around_obstacles_never_collides_and_is_reproducible() {
    let twin = Twin::new(Scene::load("s1").unwrap(), Station::new(ArmKind::Piper).unwrap(), 0).unwrap();
    let w = CollisionWorld::from_twin(&twin);
    let (start, goal) = blocked_pair(&w, &twin);
    let options = PlannerOptions { seed: 7, ..PlannerOptions::default() };
    let path = plan(&w, Arm::Left, &start, &goal, &options).unwrap();
    assert_eq!((path[0], *path.last().unwrap()), (start, goal));
    assert!(path.len() > 2, "the straight segment is blocked: the path must detour");
    // Independent dense check: 2 mrad between checked configurations (the planner checks
    // every 20 mrad with a 5 mm margin).
    for seg in path.windows(2) {
        let c = w.segment_clearance(Arm::Left, &seg[0], &seg[1], 1.0, &[], 0.002);
        assert!(c > 0.0, "the path touches something between {:?} and {:?}", seg[0], seg[1]);
    }
    // Same seed, same path.
    assert_eq!(plan(&w, Arm::Left, &start, &goal, &options).unwrap(), path);

    // Timed within the limits (finite differences of the samples).
    let vel = [1.5; 6];
    let acc = [4.0; 6];
    let dt = 0.002;
    let samples = time_parameterize(&path, &vel, &acc, dt);
    assert_eq!(samples.last().unwrap().1, goal);
    // Every window, the segment ends included (where a segment's last sample comes
    // sooner than dt and an acceleration spike would show): finite differences over the
    // samples' own times.
    let mut uneven = 0;
    for s in samples.windows(3) {
        let (h1, h2) = (s[1].0 - s[0].0, s[2].0 - s[1].0);
        assert!(h1 > 0.0 && h2 > 0.0 && h1 <= dt + 1e-12 && h2 <= dt + 1e-12, "sample times {s:?}");
        if (h1 - dt).abs() > 1e-9 || (h2 - dt).abs() > 1e-9 {
            uneven += 1;
        }
        for j in 0..6 {
            let (v1, v2) = ((s[1].1[j] - s[0].1[j]) / h1, (s[2].1[j] - s[1].1[j]) / h2);
            let a = (v2 - v1) / (0.5 * (h1 + h2));
            assert!(v2.abs() <= vel[j] * 1.01, "joint {j} at {:.3} s: {v2} rad/s", s[1].0);
            assert!(a.abs() <= acc[j] * 1.05, "joint {j} at {:.3} s: {a} rad/s^2", s[1].0);
        }
    }
    assert!(uneven > 0, "the path's segment ends were among the windows checked");
}

#[test]
fn blocked_endpoints_are_refused_with_their_clearance() {
    let twin = Twin::new(Scene::load("s1").unwrap(), Station::new(ArmKind::Piper).unwrap(), 0).unwrap();
    let w = CollisionWorld::from_twin(&twin);
    let model = &twin.station().model;
    let mount = twin.station().mount(Arm::Left);
    // A configuration with the tool in the table.
    let into_table = (0..=30)
        .flat_map(|i| (0..=30).map(move |k| [0.0, i as f64 * 0.1, -(k as f64) * 0.1, 0.0, 0.0, 0.0]))
        .find(|q| (mount * model.forward_kinematics(q, 1.0).tcp).translation.z < -0.03)
        .unwrap();
    let free = [0.0, 1.0, -0.5, 0.0, 0.6, 0.0];
    let e = plan(&w, Arm::Left, &into_table, &free, &PlannerOptions::default()).unwrap_err().to_string();
    assert!(e.contains("start configuration is not free"), "{e}");
}
