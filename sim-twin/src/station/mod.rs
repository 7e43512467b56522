//! The dual-arm station: which arm model, where the two arms are mounted, the table,
//! their home pose. [`Station::new`] is the Cobot Magic layout; a lab's own comes from a
//! station file ([`file`]).

pub mod description;
pub mod file;

use control::{ARM_DOF, Arm, JointVector};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::error::Result;
use crate::model::{ArmKind, ArmModel};
use crate::physics::arm::{ArmDrive, MotorGains, ServoResponse};

/// Two arms side by side behind the table, facing +x (Cobot Magic / Mobile ALOHA layout).
#[derive(Clone, Debug)]
pub struct Station {
    /// Arm model kind.
    pub kind: ArmKind,
    /// The model (both arms use it).
    pub model: ArmModel,
    /// Base poses in the world frame, left then right.
    pub mounts: [Isometry3<f64>; 2],
    /// Home pose in ALOHA order (rad; grippers normalized, 1 = open).
    pub home: JointVector,
    /// The table in front of the arms.
    pub table: Table,
    /// Motor gains of the joints and fingers.
    pub gains: MotorGains,
    /// How the arm joints move.
    pub drive: ArmDrive,
    /// Response of the servo drive.
    pub servo: ServoResponse,
    /// Velocity iterations (substeps) of the rapier solver per step. 3 (default) holds light
    /// objects (a 5 g wrapper) between the fingers; fewer let light or long objects slip
    /// in the grasp, more cost time and change none of the scripted subtasks.
    pub solver_iterations: usize,
    /// Stabilization passes of the rapier solver per step (they take the position
    /// correction's velocity back out of the bodies). 0 (default): a standing bottle never
    /// quite comes to rest; 1 (rapier's default) brings it to rest, but light objects
    /// (S3-4's 5 g wrapper) then drop from the grasp. `embodirsi bench collect
    /// --stabilization-iterations N` measures either (docs/results/demonstrations.md).
    pub stabilization_iterations: usize,
}

/// The table: a box whose top face is the world's z = 0, centred on y = 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Table {
    /// Half extents, m: along x (away from the arms), y and z (half the thickness).
    pub half_extents_m: [f64; 3],
    /// Centre of the tabletop along x, m.
    pub center_x_m: f64,
}

impl Default for Table {
    /// The Cobot Magic's table: 0.9 x 1.2 m, 4 cm thick, its centre 0.3 m in front of the
    /// arm bases.
    fn default() -> Self {
        Table { half_extents_m: [0.45, 0.6, 0.02], center_x_m: 0.3 }
    }
}

impl Table {
    /// True when world point `p` (m) lies inside the table's box (top face excluded).
    pub fn contains(&self, p: &nalgebra::Point3<f64>) -> bool {
        let [hx, hy, hz] = self.half_extents_m;
        (p.x - self.center_x_m).abs() < hx && p.y.abs() < hy && p.z < 0.0 && p.z > -2.0 * hz
    }
}

/// Stabilization passes of [`Station::new`].
pub const DEFAULT_STABILIZATION_ITERATIONS: usize = 0;

/// Solver iterations of [`Station::new`].
pub const DEFAULT_SOLVER_ITERATIONS: usize = 3;

/// Lateral offset of each arm base from the centre line, m.
pub const ARM_SPACING_Y: f64 = 0.3;

impl Station {
    /// The station of `kind` with its default home pose.
    pub fn new(kind: ArmKind) -> Result<Station> {
        let model = kind.load()?;
        let arm_home: [f64; 6] = match kind {
            // Piper's zero is its folded rest pose.
            ArmKind::Piper => [0.0; 6],
            // ALOHA's start pose for the ViperX.
            ArmKind::Vx300s => [0.0, -0.96, 1.16, 0.0, -0.3, 0.0],
        };
        let mut left = [1.0; ARM_DOF];
        left[..6].copy_from_slice(&arm_home);
        let mount = |y: f64| Isometry3::from_parts(Translation3::new(0.0, y, 0.0), UnitQuaternion::identity());
        Ok(Station {
            kind,
            model,
            mounts: [mount(ARM_SPACING_Y), mount(-ARM_SPACING_Y)],
            home: JointVector::from_arms(left, left),
            table: Table::default(),
            gains: MotorGains::default(),
            drive: ArmDrive::default(),
            servo: ServoResponse::default(),
            solver_iterations: DEFAULT_SOLVER_ITERATIONS,
            stabilization_iterations: DEFAULT_STABILIZATION_ITERATIONS,
        })
    }

    /// Mount pose of one arm.
    pub fn mount(&self, arm: Arm) -> &Isometry3<f64> {
        match arm {
            Arm::Left => &self.mounts[0],
            Arm::Right => &self.mounts[1],
        }
    }

    /// The six joint angles of one arm in a 14-vector.
    pub fn arm_joints(v: &JointVector, arm: Arm) -> [f64; 6] {
        let a = v.arm(arm);
        [a[0], a[1], a[2], a[3], a[4], a[5]]
    }

    /// Finger coordinates (m) for a normalized opening.
    pub fn finger_coordinates(&self, opening: f64) -> [f64; 2] {
        [self.model.fingers[0].coordinate(opening), self.model.fingers[1].coordinate(opening)]
    }
}
