//! Arm models: the kinematic chain, limits and collision primitives of one arm, loaded from URDF.

mod fk;
mod ik;
mod reach;
mod urdf;

use std::path::Path;

use nalgebra::{Isometry3, Unit, Vector3};

use crate::error::{Result, TwinError};

pub use fk::ArmPose;
pub use ik::{IkOptions, IkSolution};
pub use reach::WristReach;

/// The arm models shipped with the twin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ArmKind {
    /// AgileX Piper, the arm of CAN-based ALOHA stations such as Cobot Magic (default).
    #[default]
    Piper,
    /// Trossen / Interbotix ViperX 300 6DoF, the arm of the original ALOHA.
    Vx300s,
}

impl ArmKind {
    /// Names accepted on the command line and in scene files.
    pub const NAMES: [&'static str; 2] = ["piper", "vx300s"];

    /// Parses `piper` / `vx300s`.
    pub fn from_name(name: &str) -> Result<ArmKind> {
        match name {
            "piper" => Ok(ArmKind::Piper),
            "vx300s" => Ok(ArmKind::Vx300s),
            other => Err(TwinError::unknown("arm", other, &Self::NAMES)),
        }
    }

    /// The name.
    pub fn name(self) -> &'static str {
        match self {
            ArmKind::Piper => "piper",
            ArmKind::Vx300s => "vx300s",
        }
    }

    fn urdf_text(self) -> &'static str {
        match self {
            ArmKind::Piper => include_str!("../../assets/robots/piper.urdf"),
            ArmKind::Vx300s => include_str!("../../assets/robots/vx300s.urdf"),
        }
    }

    /// Loads the shipped model.
    pub fn load(self) -> Result<ArmModel> {
        ArmModel::from_urdf_str(self.urdf_text(), Path::new(&format!("<built-in {}.urdf>", self.name())))
    }
}

/// A collision primitive, in its link's frame (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Primitive {
    /// Box with half extents.
    Cuboid {
        /// Half extents along x, y, z.
        half: Vector3<f64>,
    },
    /// Cylinder along z.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Half the length.
        half_length: f64,
    },
    /// Capsule along z.
    Capsule {
        /// Radius.
        radius: f64,
        /// Half the length of the straight part.
        half_length: f64,
    },
    /// Sphere.
    Sphere {
        /// Radius.
        radius: f64,
    },
}

/// A primitive placed in a link frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollisionShape {
    /// Pose of the primitive in the link frame.
    pub origin: Isometry3<f64>,
    /// The primitive.
    pub primitive: Primitive,
}

/// One rigid link.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkModel {
    /// URDF link name.
    pub name: String,
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the link frame, m.
    pub center_of_mass: Vector3<f64>,
    /// Diagonal of the inertia tensor at the centre of mass, kg*m^2 (off-diagonal terms dropped).
    pub inertia: Vector3<f64>,
    /// Collision geometry.
    pub collisions: Vec<CollisionShape>,
}

/// A revolute joint of the arm chain.
#[derive(Clone, Debug, PartialEq)]
pub struct RevoluteJoint {
    /// URDF joint name.
    pub name: String,
    /// Pose of the joint frame in the parent link frame at q = 0.
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower limit, rad.
    pub lower: f64,
    /// Upper limit, rad.
    pub upper: f64,
    /// Velocity limit, rad/s (0 in the URDF means unspecified).
    pub velocity: f64,
}

/// One prismatic finger of the gripper.
#[derive(Clone, Debug, PartialEq)]
pub struct FingerJoint {
    /// URDF joint name.
    pub name: String,
    /// Pose of the joint frame in the gripper link frame at q = 0.
    pub origin: Isometry3<f64>,
    /// Sliding axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Finger coordinate when the gripper is closed, m (the limit nearer zero).
    pub closed: f64,
    /// Finger coordinate when the gripper is fully open, m.
    pub open: f64,
}

impl FingerJoint {
    /// Finger coordinate (m) for a normalized opening (0 = closed .. 1 = open), clamped.
    pub fn coordinate(&self, opening: f64) -> f64 {
        self.closed + (self.open - self.closed) * opening.clamp(0.0, 1.0)
    }

    /// The finger's travel stops (lower, upper), m, whichever way it opens.
    pub fn stops(&self) -> (f64, f64) {
        (self.closed.min(self.open), self.closed.max(self.open))
    }

    /// Normalized opening of a finger coordinate (m).
    pub fn opening(&self, coordinate: f64) -> f64 {
        ((coordinate - self.closed) / (self.open - self.closed)).clamp(0.0, 1.0)
    }
}

/// One arm: base link, six revolute joints, a two-finger gripper and a tool point.
///
/// `links[0]` is the base, `links[1..=6]` the links moved by the six joints,
/// `links[7]`, `links[8]` the two fingers. Joint order is ALOHA's (waist .. wrist_rotate).
#[derive(Clone, Debug, PartialEq)]
pub struct ArmModel {
    /// Robot name from the URDF.
    pub name: String,
    /// Links (see above).
    pub links: Vec<LinkModel>,
    /// The six revolute joints, base to wrist.
    pub joints: Vec<RevoluteJoint>,
    /// The two fingers.
    pub fingers: [FingerJoint; 2],
    /// The tool point (link `tcp`) in the frame of the last arm link.
    pub tcp: Isometry3<f64>,
}

impl ArmModel {
    /// Loads a URDF file; errors name the file and the joint or link.
    pub fn from_urdf_file(path: &Path) -> Result<ArmModel> {
        let text = std::fs::read_to_string(path).map_err(|cause| TwinError::Io { path: path.into(), cause })?;
        Self::from_urdf_str(&text, path)
    }

    /// Parses URDF text; `path` is used in error messages.
    pub fn from_urdf_str(text: &str, path: &Path) -> Result<ArmModel> {
        urdf::parse(text, path)
    }

    /// Joint limits (lower, upper) of the six revolute joints, rad.
    pub fn joint_ranges(&self) -> [(f64, f64); 6] {
        let mut out = [(0.0, 0.0); 6];
        for (o, j) in out.iter_mut().zip(&self.joints) {
            *o = (j.lower, j.upper);
        }
        out
    }
}
