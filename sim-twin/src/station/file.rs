//! A lab's station as a TOML file: the arm model, each mount's pose, the table, the home
//! pose and joint limits narrower than the model's. Every key is optional (the default is
//! the Cobot Magic layout of [`Station::new`]); unknown keys are errors naming the key;
//! bad values are errors naming the field. `sim-twin/stations/cobot_magic.toml` is the
//! default written out, to copy.
//!
//! ```toml
//! # The world frame: x away from the arms over the table, z up, z = 0 on the tabletop.
//! arm = "piper"                       # both arms' model: piper | vx300s
//! [mounts.left]
//! position_m = [0.0, 0.3, 0.0]        # the arm base in the world frame (z: above the tabletop)
//! rpy_deg = [0.0, 0.0, 0.0]           # roll, pitch, yaw about the world's x, y, z
//! [mounts.right]
//! position_m = [0.0, -0.3, 0.0]
//! rpy_deg = [0.0, 0.0, 0.0]
//! [table]
//! size_m = [0.9, 1.2]                 # tabletop extent along x and y
//! thickness_m = 0.04
//! center_x_m = 0.3                    # the tabletop's centre along x (it is centred on y = 0)
//! # home = [...]                      # 14 values, ALOHA order (rad; grippers 0..1)
//! [joint_limits]                      # both arms, rad, within the model's own ranges
//! # elbow = [-2.5, 0.0]
//! ```

use std::path::Path;

use control::{ARM_DOF, JointVector};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use serde::Deserialize;

use super::{Station, Table};
use crate::error::{Result, TwinError};
use crate::model::ArmKind;

/// The file's contents (see the module docs).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationFile {
    /// Arm model of both arms.
    #[serde(default)]
    pub arm: Option<String>,
    /// Arm base poses.
    #[serde(default)]
    pub mounts: MountsSection,
    /// The table.
    #[serde(default)]
    pub table: Option<TableSection>,
    /// Home pose, ALOHA order.
    #[serde(default)]
    pub home: Option<[f64; 14]>,
    /// Joint ranges narrower than the model's, by joint name, both arms.
    #[serde(default)]
    pub joint_limits: JointLimitsSection,
}

/// `[mounts]`.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountsSection {
    /// The left arm's base.
    pub left: Option<MountSpec>,
    /// The right arm's base.
    pub right: Option<MountSpec>,
}

/// One arm base's pose in the world frame.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountSpec {
    /// Position, m.
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw, degrees (about the world's x, y, z).
    #[serde(default)]
    pub rpy_deg: [f64; 3],
}

/// `[table]`.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableSection {
    /// Extent along x and y, m.
    pub size_m: [f64; 2],
    /// Thickness, m.
    #[serde(default = "default_thickness")]
    pub thickness_m: f64,
    /// Centre of the tabletop along x, m.
    #[serde(default = "default_center_x")]
    pub center_x_m: f64,
}

fn default_thickness() -> f64 {
    2.0 * Table::default().half_extents_m[2]
}

fn default_center_x() -> f64 {
    Table::default().center_x_m
}

/// `[joint_limits]`: `[min, max]` in rad per arm joint.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimitsSection {
    /// Joint 1.
    pub waist: Option<[f64; 2]>,
    /// Joint 2.
    pub shoulder: Option<[f64; 2]>,
    /// Joint 3.
    pub elbow: Option<[f64; 2]>,
    /// Joint 4.
    pub forearm_roll: Option<[f64; 2]>,
    /// Joint 5.
    pub wrist_angle: Option<[f64; 2]>,
    /// Joint 6.
    pub wrist_rotate: Option<[f64; 2]>,
}

impl JointLimitsSection {
    fn by_joint(&self) -> [Option<[f64; 2]>; 6] {
        [self.waist, self.shoulder, self.elbow, self.forearm_roll, self.wrist_angle, self.wrist_rotate]
    }
}

/// Closest two arm bases may be, m (closer, their links overlap at the home pose).
pub const MIN_BASE_SPACING_M: f64 = 0.15;

impl Station {
    /// The station of file `path` (see the module docs).
    pub fn load(path: &Path) -> Result<Station> {
        let text = std::fs::read_to_string(path).map_err(|cause| TwinError::Io { path: path.into(), cause })?;
        Station::from_toml_str(&text, path)
    }

    /// The station of a file's text (`path` names it in errors).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Station> {
        let file: StationFile =
            toml::from_str(text).map_err(|e| TwinError::Parse { path: path.into(), message: e.to_string() })?;
        file.build(path)
    }
}

impl StationFile {
    /// Validates and builds the station; `path` names the file in errors.
    pub fn build(&self, path: &Path) -> Result<Station> {
        let bad = |field: &str, message: String| TwinError::invalid(path, field, message);
        let kind = match &self.arm {
            Some(name) => ArmKind::from_name(name).map_err(|e| bad("arm", e.to_string()))?,
            None => ArmKind::default(),
        };
        let mut station = Station::new(kind)?;
        if let Some(t) = self.table {
            let ok = |v: f64| v.is_finite() && v > 0.0 && v <= 10.0;
            if !(ok(t.size_m[0]) && ok(t.size_m[1])) {
                return Err(bad("table.size_m", format!("{:?} m: expected two sizes in (0, 10] m", t.size_m)));
            }
            if !(t.thickness_m.is_finite() && t.thickness_m > 0.0 && t.thickness_m <= 1.0) {
                return Err(bad("table.thickness_m", format!("{} m: expected (0, 1] m", t.thickness_m)));
            }
            if !(t.center_x_m.is_finite() && t.center_x_m.abs() <= 10.0) {
                return Err(bad("table.center_x_m", format!("{} m: expected within 10 m", t.center_x_m)));
            }
            station.table = Table {
                half_extents_m: [t.size_m[0] / 2.0, t.size_m[1] / 2.0, t.thickness_m / 2.0],
                center_x_m: t.center_x_m,
            };
        }
        for (k, side) in [self.mounts.left, self.mounts.right].into_iter().enumerate() {
            let name = ["left", "right"][k];
            let Some(m) = side else { continue };
            if m.position_m.iter().any(|v| !v.is_finite() || v.abs() > 10.0) {
                return Err(bad(
                    &format!("mounts.{name}.position_m"),
                    format!("{:?}: expected within 10 m", m.position_m),
                ));
            }
            if m.rpy_deg.iter().any(|v| !v.is_finite() || v.abs() > 180.0) {
                return Err(bad(
                    &format!("mounts.{name}.rpy_deg"),
                    format!("{:?}: expected -180..=180 deg", m.rpy_deg),
                ));
            }
            let [r, p, y] = m.rpy_deg.map(f64::to_radians);
            let [px, py, pz] = m.position_m;
            station.mounts[k] =
                Isometry3::from_parts(Translation3::new(px, py, pz), UnitQuaternion::from_euler_angles(r, p, y));
        }
        for (k, name) in ["left", "right"].into_iter().enumerate() {
            let base = Point3::from(station.mounts[k].translation.vector);
            if station.table.contains(&base) {
                return Err(bad(
                    &format!("mounts.{name}.position_m"),
                    format!("{:?} m is inside the table (its top face is z = 0)", base.coords.as_slice()),
                ));
            }
        }
        let spacing = (station.mounts[0].translation.vector - station.mounts[1].translation.vector).norm();
        if spacing < MIN_BASE_SPACING_M {
            return Err(bad("mounts", format!("the bases are {spacing:.3} m apart, less than {MIN_BASE_SPACING_M} m")));
        }
        let names = control::joint::ARM_JOINT_NAMES;
        for (j, limit) in self.joint_limits.by_joint().into_iter().enumerate() {
            let Some([lo, hi]) = limit else { continue };
            let model = &mut station.model.joints[j];
            let field = format!("joint_limits.{}", names[j]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(bad(&field, format!("[{lo}, {hi}]: expected min < max")));
            }
            if lo < model.lower - 1e-9 || hi > model.upper + 1e-9 {
                return Err(bad(
                    &field,
                    format!(
                        "[{lo}, {hi}] rad reaches beyond the {} model's [{}, {}]",
                        kind.name(),
                        model.lower,
                        model.upper
                    ),
                ));
            }
            (model.lower, model.upper) = (lo, hi);
        }
        // The home pose (given, or the model's) must lie within the ranges in force.
        let home = self.home.map(JointVector).unwrap_or(station.home);
        let ranges = station.model.joint_ranges();
        for (i, q) in home.0.iter().enumerate() {
            let (arm, j) = (i / ARM_DOF, i % ARM_DOF);
            let ok = match ranges.get(j) {
                Some(&(lo, hi)) => q.is_finite() && (lo..=hi).contains(q),
                None => q.is_finite() && (0.0..=1.0).contains(q),
            };
            if !ok {
                let side = ["left", "right"][arm];
                return Err(bad(&format!("home[{i}]"), format!("{side} {} = {q} is outside its range", names[j])));
            }
        }
        station.home = home;
        Ok(station)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<Station> {
        Station::from_toml_str(text, Path::new("station.toml"))
    }

    #[test]
    fn an_empty_file_is_the_default_station() {
        let (a, b) = (load("").unwrap(), Station::new(ArmKind::Piper).unwrap());
        assert_eq!((a.mounts, a.home, a.table), (b.mounts, b.home, b.table));
    }

    #[test]
    fn the_shipped_default_file_is_the_default_station() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("stations/cobot_magic.toml");
        let (a, b) = (Station::load(&path).unwrap(), Station::new(ArmKind::Piper).unwrap());
        assert_eq!((a.kind, a.mounts, a.home, a.table), (b.kind, b.mounts, b.home, b.table));
        assert_eq!(a.model.joint_ranges(), b.model.joint_ranges());
    }

    #[test]
    fn mounts_table_home_and_limits_are_read() {
        let s = load(
            "arm = \"piper\"\n[mounts.left]\nposition_m = [0.0, 0.35, 0.0]\nrpy_deg = [0.0, 0.0, 5.0]\n\
             [table]\nsize_m = [1.0, 1.4]\nthickness_m = 0.05\n[joint_limits]\nelbow = [-2.5, 0.0]\n",
        )
        .unwrap();
        assert!((s.mounts[0].translation.y - 0.35).abs() < 1e-12);
        assert!((s.mounts[0].rotation.euler_angles().2 - 5f64.to_radians()).abs() < 1e-12);
        assert!((s.mounts[1].translation.y + 0.3).abs() < 1e-12);
        assert_eq!(s.table.half_extents_m, [0.5, 0.7, 0.025]);
        assert_eq!(s.model.joint_ranges()[2], (-2.5, 0.0));
    }

    #[test]
    fn bad_values_name_their_field() {
        let cases = [
            ("[mounts.left]\nposition_m = [0.3, 0.3, -0.01]\n", "mounts.left.position_m", "inside the table"),
            ("[mounts.right]\nposition_m = [0.0, 0.25, 0.0]\n", "mounts", "apart"),
            ("[mounts.right]\nposition_m = [0.0, -0.3, 0.0]\nrpy_deg = [0.0, 0.0, 200.0]\n", "rpy_deg", "-180"),
            ("[joint_limits]\nelbow = [-4.0, 0.0]\n", "joint_limits.elbow", "beyond the piper model"),
            ("[joint_limits]\nwaist = [1.0, 0.5]\n", "joint_limits.waist", "min < max"),
            ("[table]\nsize_m = [0.0, 1.0]\n", "table.size_m", "(0, 10]"),
            ("home = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0.5, 0, 0, 0, 1]\n", "home[9]", "right elbow"),
            ("arm = \"ur5\"\n", "arm", "unknown arm"),
        ];
        for (text, field, says) in cases {
            let e = load(text).unwrap_err().to_string();
            assert!(e.contains(field) && e.contains(says), "{text:?}: {e}");
        }
        let e = load("[mounts.left]\nposition = [0.0, 0.3, 0.0]\n").unwrap_err().to_string();
        assert!(e.contains("position"), "{e}");
    }
}
