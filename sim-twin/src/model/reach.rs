//! A necessary condition for reaching a tool pose, cheap enough to run before the
//! iterative IK (which spends its every iteration on every seed before it gives up on a
//! pose out of reach). The wrist, the origin of the fifth link, sits on a small circle
//! about the last joint's axis fixed in the tool frame; and no joint angles put it
//! farther from the first link's origin than the link offsets in between add up to.

use nalgebra::{Isometry3, Point3};

use super::ArmModel;

/// Where the wrist can be, from the geometry of an [`ArmModel`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WristReach {
    /// Centre of the wrist's circle about the last joint's axis, in the tool frame, m.
    pub centre_in_tool: Point3<f64>,
    /// Radius of that circle, m (0 when the wrist is on the last joint's axis).
    pub radius: f64,
    /// Origin of the first link (on the first joint's axis), base frame, m.
    pub shoulder: Point3<f64>,
    /// Farthest the wrist gets from `shoulder`, m: the joint offsets from the second
    /// joint to the fifth, added up (the triangle inequality, so a bound, not a reach).
    pub farthest: f64,
}

impl ArmModel {
    /// The wrist's bounds (see the module docs).
    pub fn wrist_reach(&self) -> WristReach {
        // The fifth link's origin seen from the sixth link's frame turns about the sixth
        // joint's axis as that joint turns: split it into along-axis and radial parts.
        let last = &self.joints[5];
        let wrist_in_joint = last.origin.inverse().translation.vector;
        let axis = last.axis.into_inner();
        let along = axis * wrist_in_joint.dot(&axis);
        let centre_in_tool = self.tcp.inverse() * Point3::from(along);
        WristReach {
            centre_in_tool,
            radius: (wrist_in_joint - along).norm(),
            shoulder: Point3::from(self.joints[0].origin.translation.vector),
            farthest: self.joints[1..5].iter().map(|j| j.origin.translation.vector.norm()).sum(),
        }
    }

    /// True when no joint angles (limits aside) put the tool within
    /// `position_tolerance` m and `rotation_tolerance` rad of `target` (base frame).
    /// `false` says nothing: the pose may still be out of reach.
    pub fn certainly_out_of_reach(
        &self,
        target: &Isometry3<f64>,
        position_tolerance: f64,
        rotation_tolerance: f64,
    ) -> bool {
        let w = self.wrist_reach();
        let wrist = target * w.centre_in_tool;
        // A tool within the tolerances moves the wrist's centre by at most this much.
        let slack = position_tolerance + rotation_tolerance * w.centre_in_tool.coords.norm();
        (wrist - w.shoulder).norm() > w.farthest + w.radius + slack
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand_chacha::rand_core::{Rng, SeedableRng};

    use crate::model::ArmKind;

    #[test]
    fn every_pose_the_arm_takes_is_within_the_bound_and_far_poses_are_not() {
        for kind in [ArmKind::Piper, ArmKind::Vx300s] {
            let m = kind.load().unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let ranges = m.joint_ranges();
            let mut tightest = f64::INFINITY;
            for _ in 0..5000 {
                let q: [f64; 6] = std::array::from_fn(|j| {
                    let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
                    ranges[j].0 + u * (ranges[j].1 - ranges[j].0)
                });
                let tcp = m.forward_kinematics(&q, 0.0).tcp;
                assert!(!m.certainly_out_of_reach(&tcp, 0.0, 0.0), "{kind:?} reaches {q:?}");
                let w = m.wrist_reach();
                tightest = tightest.min(w.farthest + w.radius - ((tcp * w.centre_in_tool) - w.shoulder).norm());
            }
            // The bound is tight: stretched out, the arm comes within a few mm of it.
            assert!(tightest < 0.02, "{kind:?}: {tightest}");
            let far = Isometry3::from_parts(Translation3::new(1.5, 0.0, 0.2), UnitQuaternion::identity());
            assert!(m.certainly_out_of_reach(&far, 1e-3, 1e-2));
        }
    }
}
