//! FK / IK round trip within 1e-6 m (and 1e-5 rad) on random reachable poses of both arm
//! models.

use motion::kinematics::solve;
use sim_twin::ArmKind;

#[test]
fn ik_reproduces_random_reachable_poses_to_a_micrometre() {
    for kind in [ArmKind::Piper, ArmKind::Vx300s] {
        let model = kind.load().unwrap();
        let ranges = model.joint_ranges();
        let mut x = 0x1234_5678_9abc_def0u64;
        let mut unit = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut solved = 0;
        for _ in 0..40 {
            // A reachable pose: FK of a random configuration well inside the limits.
            let q: [f64; 6] = std::array::from_fn(|j| {
                let (lo, hi) = ranges[j];
                lo + (0.1 + 0.8 * unit()) * (hi - lo)
            });
            let target = model.forward_kinematics(&q, 0.0).tcp;
            let mid: [f64; 6] = std::array::from_fn(|j| 0.5 * (ranges[j].0 + ranges[j].1));
            let Some(s) = solve(&model, &target, &mid) else {
                eprintln!("{kind:?}: no solution for {q:?}");
                continue;
            };
            let back = model.forward_kinematics(&s.q, 0.0).tcp;
            let dp = (back.translation.vector - target.translation.vector).norm();
            let dr = (back.rotation * target.rotation.inverse()).angle();
            assert!(dp < 1e-6 && dr < 1e-5, "{kind:?}: {dp} m, {dr} rad for {q:?}");
            solved += 1;
        }
        assert_eq!(solved, 40);
    }
}
