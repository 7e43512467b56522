//! 14-DoF joint vectors of a dual-arm ALOHA station, in ALOHA order.

use core::ops::{Index, IndexMut};

use serde::{Deserialize, Serialize};

/// Number of joints of one arm, gripper included (6 revolute joints + 1 gripper).
pub const ARM_DOF: usize = 7;
/// Number of joints of the dual-arm station: left arm then right arm.
pub const DOF: usize = 2 * ARM_DOF;
/// Index of the gripper inside one arm's 7 joints.
pub const GRIPPER_IN_ARM: usize = 6;
/// Indices of the two grippers in a [`JointVector`].
pub const GRIPPERS: [usize; 2] = [GRIPPER_IN_ARM, ARM_DOF + GRIPPER_IN_ARM];

/// Names of one arm's joints in ALOHA order.
pub const ARM_JOINT_NAMES: [&str; ARM_DOF] =
    ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper"];

/// Names of all 14 joints in ALOHA order, prefixed by arm (`left_waist`, ..., `right_gripper`).
pub const JOINT_NAMES: [&str; DOF] = [
    "left_waist",
    "left_shoulder",
    "left_elbow",
    "left_forearm_roll",
    "left_wrist_angle",
    "left_wrist_rotate",
    "left_gripper",
    "right_waist",
    "right_shoulder",
    "right_elbow",
    "right_forearm_roll",
    "right_wrist_angle",
    "right_wrist_rotate",
    "right_gripper",
];

/// One of the two arms of the station.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arm {
    /// The operator's left arm (indices 0..7).
    Left,
    /// The operator's right arm (indices 7..14).
    Right,
}

impl Arm {
    /// Both arms, left first (ALOHA order).
    pub const BOTH: [Arm; 2] = [Arm::Left, Arm::Right];

    /// Offset of this arm's first joint in a [`JointVector`].
    pub const fn offset(self) -> usize {
        match self {
            Arm::Left => 0,
            Arm::Right => ARM_DOF,
        }
    }

    /// The other arm.
    pub const fn other(self) -> Arm {
        match self {
            Arm::Left => Arm::Right,
            Arm::Right => Arm::Left,
        }
    }
}

/// A value per joint of the dual-arm station, in ALOHA order: left
/// `[waist, shoulder, elbow, forearm_roll, wrist_angle, wrist_rotate, gripper]`,
/// then right in the same order.
///
/// The unit depends on use: revolute joints in rad (rad/s, rad/s^2, N*m for
/// positions, velocities, accelerations, efforts); grippers in normalized opening
/// (0 = closed .. 1 = open) and its rates (1/s, 1/s^2), effort in N*m of the gripper motor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct JointVector(pub [f64; DOF]);

impl JointVector {
    /// All joints zero.
    pub const ZERO: JointVector = JointVector([0.0; DOF]);

    /// The same value for every joint.
    pub const fn splat(value: f64) -> Self {
        JointVector([value; DOF])
    }

    /// Builds the vector from two 7-joint arms (left, right).
    pub fn from_arms(left: [f64; ARM_DOF], right: [f64; ARM_DOF]) -> Self {
        let mut v = [0.0; DOF];
        v[..ARM_DOF].copy_from_slice(&left);
        v[ARM_DOF..].copy_from_slice(&right);
        JointVector(v)
    }

    /// One arm's 7 values (6 joints then gripper).
    pub fn arm(&self, arm: Arm) -> &[f64] {
        &self.0[arm.offset()..arm.offset() + ARM_DOF]
    }

    /// One arm's 7 values, mutable.
    pub fn arm_mut(&mut self, arm: Arm) -> &mut [f64] {
        &mut self.0[arm.offset()..arm.offset() + ARM_DOF]
    }

    /// True when every entry is finite (no NaN, no infinity).
    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|x| x.is_finite())
    }

    /// Linear interpolation `self + (other - self) * alpha`, per joint.
    pub fn lerp(&self, other: &JointVector, alpha: f64) -> JointVector {
        let mut out = *self;
        for (o, b) in out.0.iter_mut().zip(other.0.iter()) {
            *o += (*b - *o) * alpha;
        }
        out
    }

    /// Largest absolute per-joint difference to `other`.
    pub fn max_abs_diff(&self, other: &JointVector) -> f64 {
        self.0.iter().zip(other.0.iter()).fold(0.0, |m, (a, b)| f64::max(m, libm::fabs(a - b)))
    }
}

impl Default for JointVector {
    fn default() -> Self {
        Self::ZERO
    }
}

impl Index<usize> for JointVector {
    type Output = f64;
    fn index(&self, i: usize) -> &f64 {
        &self.0[i]
    }
}

impl IndexMut<usize> for JointVector {
    fn index_mut(&mut self, i: usize) -> &mut f64 {
        &mut self.0[i]
    }
}

/// A set of joints, bit `i` for joint `i` of a [`JointVector`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct JointMask(pub u16);

impl JointMask {
    /// No joint.
    pub const NONE: JointMask = JointMask(0);

    /// Adds joint `i`.
    pub fn insert(&mut self, i: usize) {
        self.0 |= 1 << i;
    }

    /// True when joint `i` is in the set.
    pub fn contains(self, i: usize) -> bool {
        self.0 & (1 << i) != 0
    }

    /// True when no joint is in the set.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arms_split_in_aloha_order() {
        let v = JointVector::from_arms([1.0; 7], [2.0; 7]);
        assert_eq!(v.arm(Arm::Left), &[1.0; 7]);
        assert_eq!(v.arm(Arm::Right), &[2.0; 7]);
        assert_eq!(JOINT_NAMES[GRIPPERS[1]], "right_gripper");
        assert_eq!(JOINT_NAMES[ARM_DOF], "right_waist");
    }

    #[test]
    fn lerp_and_finiteness() {
        let a = JointVector::ZERO;
        let b = JointVector::splat(2.0);
        assert_eq!(a.lerp(&b, 0.25), JointVector::splat(0.5));
        let mut c = b;
        c[3] = f64::NAN;
        assert!(!c.is_finite());
        assert_eq!(a.max_abs_diff(&b), 2.0);
    }
}
