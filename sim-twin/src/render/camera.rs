//! The three ALOHA cameras: head (`cam_high`) fixed over the table, one on each wrist.

use control::Arm;
use rapier3d::math::{Pose, Rotation, Vector};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TwinError};

/// Which camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraName {
    /// Head camera above and behind the arms, looking at the table.
    CamHigh,
    /// On the left wrist, looking along the gripper.
    CamLeftWrist,
    /// On the right wrist, looking along the gripper.
    CamRightWrist,
}

impl CameraName {
    /// All three, in LeRobot's feature order.
    pub const ALL: [CameraName; 3] = [CameraName::CamHigh, CameraName::CamLeftWrist, CameraName::CamRightWrist];

    /// ALOHA / LeRobot name (`cam_high`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            CameraName::CamHigh => "cam_high",
            CameraName::CamLeftWrist => "cam_left_wrist",
            CameraName::CamRightWrist => "cam_right_wrist",
        }
    }

    /// Parses an ALOHA camera name.
    pub fn from_name(name: &str) -> Result<CameraName> {
        CameraName::ALL
            .into_iter()
            .find(|c| c.as_str() == name)
            .ok_or_else(|| TwinError::unknown("camera", name, &["cam_high", "cam_left_wrist", "cam_right_wrist"]))
    }
}

/// Where a camera sits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraMount {
    /// Fixed in the world; the pose maps camera coordinates to world.
    World(Pose),
    /// On an arm's tool frame; the pose maps camera coordinates to the tool frame.
    Wrist(Arm, Pose),
}

/// A pinhole camera with OpenCV axes (x right, y down, z forward).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Which camera.
    pub name: CameraName,
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Vertical field of view, rad.
    pub fov_y: f32,
    /// Mount.
    pub mount: CameraMount,
}

/// A camera pose looking from `eye` at `target` (world, z up), OpenCV axes.
pub fn look_at(eye: Vector, target: Vector) -> Pose {
    let z = (target - eye).normalize();
    let x = z.cross(Vector::Z).normalize();
    let y = z.cross(x);
    Pose::from_parts(eye, Rotation::from_mat3(&rapier3d::math::glamx::Mat3::from_cols(x, y, z)))
}

impl Camera {
    /// The default rig at `width` x `height` (`cameras/rigs/aloha.toml` describes the
    /// same cameras; a test keeps them equal): head camera 0.6 m up behind the arms,
    /// wrist cameras 9 cm behind the tool point on the top of the gripper (tool +y),
    /// pitched towards the fingers, which show at the bottom of the image.
    pub fn default_rig(width: usize, height: usize) -> [Camera; 3] {
        let wrist = Pose::from_parts(
            Vector::new(0.0, 0.06, -0.09),
            Rotation::from_rotation_z(std::f32::consts::PI) * Rotation::from_rotation_x(-0.35),
        );
        [
            Camera {
                name: CameraName::CamHigh,
                width,
                height,
                fov_y: 55f32.to_radians(),
                mount: CameraMount::World(look_at(Vector::new(-0.12, 0.0, 0.62), Vector::new(0.36, 0.0, 0.0))),
            },
            Camera {
                name: CameraName::CamLeftWrist,
                width,
                height,
                fov_y: 70f32.to_radians(),
                mount: CameraMount::Wrist(Arm::Left, wrist),
            },
            Camera {
                name: CameraName::CamRightWrist,
                width,
                height,
                fov_y: 70f32.to_radians(),
                mount: CameraMount::Wrist(Arm::Right, wrist),
            },
        ]
    }

    /// The twin's model of a rig camera (`cameras::Rig`): its ALOHA name, resolution,
    /// vertical field of view from `fy` and mount. The rasterizer is an ideal pinhole
    /// centred on the image: the principal point, `fx` != `fy` and lens distortion of a
    /// calibration are not rendered.
    pub fn from_spec(spec: &cameras::CameraSpec) -> Result<Camera> {
        let name = CameraName::from_name(&spec.name)?;
        let v = |a: &[f64; 3]| Vector::new(a[0] as f32, a[1] as f32, a[2] as f32);
        let mount = match &spec.mount {
            cameras::rig::Mount::World { eye, look_at: target } => CameraMount::World(look_at(v(eye), v(target))),
            cameras::rig::Mount::Wrist { arm, xyz, rpy } => {
                let arm = match arm {
                    cameras::rig::WristArm::Left => Arm::Left,
                    cameras::rig::WristArm::Right => Arm::Right,
                };
                let rotation = Rotation::from_rotation_z(rpy[2] as f32)
                    * Rotation::from_rotation_y(rpy[1] as f32)
                    * Rotation::from_rotation_x(rpy[0] as f32);
                CameraMount::Wrist(arm, Pose::from_parts(v(xyz), rotation))
            }
        };
        let camera = Camera {
            name,
            width: spec.width,
            height: spec.height,
            fov_y: spec.intrinsics.fov_y(spec.height) as f32,
            mount,
        };
        camera.check()?;
        Ok(camera)
    }

    /// The twin's cameras of a rig, in its order.
    pub fn from_rig(rig: &cameras::Rig) -> Result<Vec<Camera>> {
        rig.cameras.iter().map(Camera::from_spec).collect()
    }

    /// Checks the image size (1..=4096 px per side) and field of view (0..170 deg).
    pub fn check(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 || self.width > 4096 || self.height > 4096 {
            return Err(TwinError::invalid(
                "<camera>",
                format!("{}.resolution", self.name.as_str()),
                format!("{}x{} must be within 1..=4096 px per side", self.width, self.height),
            ));
        }
        if !(self.fov_y > 0.0 && self.fov_y < 170f32.to_radians()) {
            return Err(TwinError::invalid(
                "<camera>",
                format!("{}.fov", self.name.as_str()),
                "must be in (0, 170) deg",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_rig_file_is_the_twins_default_rig() {
        let from_file = Camera::from_rig(&cameras::Rig::aloha_default()).unwrap();
        let default = Camera::default_rig(640, 480);
        for (a, b) in from_file.iter().zip(&default) {
            assert_eq!((a.name, a.width, a.height), (b.name, b.width, b.height));
            assert!((a.fov_y - b.fov_y).abs() < 1e-6, "{:?}", a.name);
            let (pa, pb) = match (a.mount, b.mount) {
                (CameraMount::World(pa), CameraMount::World(pb)) => (pa, pb),
                (CameraMount::Wrist(x, pa), CameraMount::Wrist(y, pb)) if x == y => (pa, pb),
                m => panic!("mounts differ: {m:?}"),
            };
            assert!((pa.translation - pb.translation).length() < 1e-6, "{:?}", a.name);
            assert!(pa.rotation.angle_between(pb.rotation) < 1e-5, "{:?}: {:?} vs {:?}", a.name, pa, pb);
        }
    }

    #[test]
    fn a_rig_camera_without_an_aloha_name_is_refused_by_the_twin() {
        let text = cameras::rig::DEFAULT_RIG_TOML.replacen("name = \"cam_high\"", "name = \"cam_top\"", 1);
        let rig = cameras::Rig::parse(&text, "rig", std::path::Path::new(".")).unwrap();
        assert!(Camera::from_rig(&rig).unwrap_err().to_string().contains("cam_top"));
    }
}
