//! Per-joint position, velocity, acceleration and jerk limits, with validation that names the field.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::joint::{ARM_DOF, ARM_JOINT_NAMES, Arm, DOF};

/// Limits of one joint. Revolute joints in rad, rad/s, rad/s^2, rad/s^3; the
/// gripper in normalized opening (0 = closed .. 1 = open) and its rates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimit {
    /// Lowest allowed position.
    pub min: f64,
    /// Highest allowed position.
    pub max: f64,
    /// Largest allowed speed (absolute value), > 0.
    pub velocity: f64,
    /// Largest allowed acceleration (absolute value), > 0.
    pub acceleration: f64,
    /// Optional largest jerk (absolute value), > 0. Applied where it does not
    /// conflict with the hard position, velocity and acceleration limits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jerk: Option<f64>,
}

impl JointLimit {
    const fn revolute(min: f64, max: f64, velocity: f64, acceleration: f64) -> Self {
        JointLimit { min, max, velocity, acceleration, jerk: None }
    }

    /// Checks the limit is usable; `what` names the offending quantity.
    pub fn check(&self) -> Result<(), LimitProblem> {
        let all = [self.min, self.max, self.velocity, self.acceleration, self.jerk.unwrap_or(1.0)];
        if all.iter().any(|x| !x.is_finite()) {
            return Err(LimitProblem::NotFinite);
        }
        if self.min > self.max {
            return Err(LimitProblem::MinAboveMax { min: self.min, max: self.max });
        }
        if self.velocity <= 0.0 {
            return Err(LimitProblem::NotPositive { what: "velocity", value: self.velocity });
        }
        if self.acceleration <= 0.0 {
            return Err(LimitProblem::NotPositive { what: "acceleration", value: self.acceleration });
        }
        if let Some(j) = self.jerk
            && j <= 0.0
        {
            return Err(LimitProblem::NotPositive { what: "jerk", value: j });
        }
        Ok(())
    }
}

/// What is wrong with a [`JointLimit`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LimitProblem {
    /// A value is NaN or infinite.
    NotFinite,
    /// The position range is empty.
    MinAboveMax {
        /// Configured minimum.
        min: f64,
        /// Configured maximum.
        max: f64,
    },
    /// A rate limit is zero or negative.
    NotPositive {
        /// Which limit (`velocity`, `acceleration`, `jerk`).
        what: &'static str,
        /// Its value.
        value: f64,
    },
}

/// A limit that failed validation, with the config path of the joint.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub struct LimitsError {
    /// Arm of the bad joint.
    pub arm: Arm,
    /// Joint name within the arm (`waist` .. `gripper`).
    pub joint: &'static str,
    /// What is wrong.
    pub problem: LimitProblem,
}

impl fmt::Display for LimitsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let arm = match self.arm {
            Arm::Left => "left",
            Arm::Right => "right",
        };
        write!(f, "limits.{arm}.{}: ", self.joint)?;
        match self.problem {
            LimitProblem::NotFinite => write!(f, "every limit must be a finite number"),
            LimitProblem::MinAboveMax { min, max } => {
                write!(f, "min ({min}) is greater than max ({max})")
            }
            LimitProblem::NotPositive { what, value } => {
                write!(f, "{what} must be > 0, got {value}")
            }
        }
    }
}

/// Limits of one arm's joints, named as in ALOHA. Joints not given in a config keep the Piper limits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[allow(missing_docs)] // the field names are the joint names
pub struct ArmLimits {
    pub waist: JointLimit,
    pub shoulder: JointLimit,
    pub elbow: JointLimit,
    pub forearm_roll: JointLimit,
    pub wrist_angle: JointLimit,
    pub wrist_rotate: JointLimit,
    /// Gripper opening range, normalized (default 0 = closed .. 1 = open).
    pub gripper: JointLimit,
}

impl Default for ArmLimits {
    fn default() -> Self {
        ArmLimits::PIPER
    }
}

impl ArmLimits {
    /// AgileX Piper joint ranges (the vendor SDK's joint limits, rad) with
    /// conservative rate limits (3 rad/s, 10 rad/s^2); gripper 0..1 at 2 /s, 20 /s^2.
    pub const PIPER: ArmLimits = ArmLimits {
        waist: JointLimit::revolute(-2.618, 2.618, 3.0, 10.0),
        shoulder: JointLimit::revolute(0.0, core::f64::consts::PI, 3.0, 10.0),
        elbow: JointLimit::revolute(-2.967, 0.0, 3.0, 10.0),
        forearm_roll: JointLimit::revolute(-1.745, 1.745, 3.0, 10.0),
        wrist_angle: JointLimit::revolute(-1.22, 1.22, 3.0, 10.0),
        wrist_rotate: JointLimit::revolute(-2.094, 2.094, 3.0, 10.0),
        gripper: JointLimit::revolute(0.0, 1.0, 2.0, 20.0),
    };

    /// The seven limits in ALOHA order.
    pub const fn as_array(&self) -> [JointLimit; ARM_DOF] {
        [self.waist, self.shoulder, self.elbow, self.forearm_roll, self.wrist_angle, self.wrist_rotate, self.gripper]
    }
}

/// Limits of the dual-arm station, as written in a config file (`[limits.left.elbow]` ...).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StationLimits {
    /// Left arm.
    pub left: ArmLimits,
    /// Right arm.
    pub right: ArmLimits,
}

impl Default for StationLimits {
    fn default() -> Self {
        StationLimits { left: ArmLimits::PIPER, right: ArmLimits::PIPER }
    }
}

impl StationLimits {
    /// Validates every joint and flattens to ALOHA order.
    pub fn to_joint_limits(&self) -> Result<JointLimits, LimitsError> {
        let mut out = [self.left.waist; DOF];
        for (arm, limits) in [(Arm::Left, &self.left), (Arm::Right, &self.right)] {
            for (i, limit) in limits.as_array().iter().enumerate() {
                limit.check().map_err(|problem| LimitsError { arm, joint: ARM_JOINT_NAMES[i], problem })?;
                out[arm.offset() + i] = *limit;
            }
        }
        Ok(JointLimits(out))
    }
}

/// Validated limits of all 14 joints in ALOHA order. Build with
/// [`StationLimits::to_joint_limits`], which guarantees min <= max and positive rates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits(pub(crate) [JointLimit; DOF]);

impl JointLimits {
    /// Limits of joint `i` (ALOHA order).
    pub fn joint(&self, i: usize) -> &JointLimit {
        &self.0[i]
    }

    /// All 14 limits.
    pub fn as_slice(&self) -> &[JointLimit; DOF] {
        &self.0
    }
}

impl Default for JointLimits {
    /// Piper limits on both arms (the unit tests check they pass validation).
    fn default() -> Self {
        let arm = ArmLimits::PIPER.as_array();
        let mut out = [arm[0]; DOF];
        out[..ARM_DOF].copy_from_slice(&arm);
        out[ARM_DOF..].copy_from_slice(&arm);
        JointLimits(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn piper_defaults_are_valid() {
        assert!(StationLimits::default().to_joint_limits().is_ok());
        assert_eq!(JointLimits::default().joint(2).min, -2.967);
    }

    #[test]
    fn min_above_max_names_the_joint() {
        let mut s = StationLimits::default();
        s.right.elbow.min = 0.5;
        s.right.elbow.max = 0.1;
        let err = s.to_joint_limits().unwrap_err();
        let text = std::format!("{err}");
        assert_eq!(text, "limits.right.elbow: min (0.5) is greater than max (0.1)");
    }

    #[test]
    fn zero_velocity_is_rejected() {
        let mut s = StationLimits::default();
        s.left.gripper.velocity = 0.0;
        let text = std::format!("{}", s.to_joint_limits().unwrap_err());
        assert!(text.starts_with("limits.left.gripper: velocity must be > 0"), "{text}");
    }
}
