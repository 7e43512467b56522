//! Forward kinematics of an [`ArmModel`], in the arm's base frame (f64).

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::ArmModel;

/// Poses of every link and the tool point, in the arm's base frame (m).
#[derive(Clone, Debug, PartialEq)]
pub struct ArmPose {
    /// Link frames in the order of [`ArmModel::links`].
    pub links: Vec<Isometry3<f64>>,
    /// The tool point between the finger pads.
    pub tcp: Isometry3<f64>,
}

impl ArmModel {
    /// Link and tool poses for joint angles `q` (rad, waist .. wrist_rotate) and a
    /// normalized gripper opening (0 = closed .. 1 = open).
    pub fn forward_kinematics(&self, q: &[f64; 6], opening: f64) -> ArmPose {
        let mut links = Vec::with_capacity(self.links.len());
        let mut frame = Isometry3::identity();
        links.push(frame);
        for (joint, angle) in self.joints.iter().zip(q) {
            frame = frame * joint.origin * UnitQuaternion::from_axis_angle(&joint.axis, *angle);
            links.push(frame);
        }
        let gripper = frame;
        for finger in &self.fingers {
            let slide = Translation3::from(finger.axis.into_inner() * finger.coordinate(opening));
            links.push(gripper * finger.origin * slide);
        }
        ArmPose { links, tcp: gripper * self.tcp }
    }
}

#[cfg(test)]
mod tests {
    use crate::model::ArmKind;

    #[test]
    fn vx300s_at_zero_reaches_forward_at_the_published_offsets() {
        let m = ArmKind::Vx300s.load().unwrap();
        let pose = m.forward_kinematics(&[0.0; 6], 0.0);
        // Waist 0.079 + shoulder 0.04805 + upper arm 0.3 up; 0.05955 + 0.2 + 0.1 + 0.069744 + tcp 0.1 forward.
        let p = pose.tcp.translation.vector;
        assert!((p.x - (0.05955 + 0.2 + 0.1 + 0.069744 + 0.1)).abs() < 1e-12, "{p}");
        assert!(p.y.abs() < 1e-12);
        assert!((p.z - (0.079 + 0.04805 + 0.3)).abs() < 1e-12);
    }

    #[test]
    fn waist_rotation_turns_the_tool_about_z() {
        let m = ArmKind::Piper.load().unwrap();
        let q = [0.0, 1.2, -1.0, 0.0, 0.3, 0.0];
        let a = m.forward_kinematics(&q, 0.5).tcp.translation.vector;
        let mut q2 = q;
        q2[0] = std::f64::consts::FRAC_PI_2;
        let b = m.forward_kinematics(&q2, 0.5).tcp.translation.vector;
        assert!((a.z - b.z).abs() < 1e-12);
        assert!((a.xy().norm() - b.xy().norm()).abs() < 1e-12);
        assert!((b.x + a.y).abs() < 1e-9 && (b.y - a.x).abs() < 1e-9, "{a} -> {b}");
    }

    #[test]
    fn fingers_open_symmetrically() {
        for kind in [ArmKind::Piper, ArmKind::Vx300s] {
            let m = kind.load().unwrap();
            let closed = m.forward_kinematics(&[0.0; 6], 0.0);
            let open = m.forward_kinematics(&[0.0; 6], 1.0);
            let gap = |p: &super::ArmPose| (p.links[7].translation.vector - p.links[8].translation.vector).norm();
            assert!(gap(&open) > gap(&closed) + 0.06, "{kind:?}: {} -> {}", gap(&closed), gap(&open));
        }
    }
}
