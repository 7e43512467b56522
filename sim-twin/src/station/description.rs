//! The station as a robot description: one URDF of both arms on their mounts and the
//! table (what Foxglove's 3D panel draws), and the transform of every joint of that tree
//! for a joint position (what moves the drawing). The robot process and the twin publish
//! the same frames, from the same station, so a log of either shows the arms where the
//! twin's forward kinematics puts them.
//!
//! Frames: `world` (the station's world frame, z = 0 on the tabletop), `table`, and per
//! arm its URDF's links prefixed with the side (`left/base_link` .. `left/link6`, the
//! fingers, `left/tcp`).

use std::fmt::Write as _;

use control::joint::GRIPPER_IN_ARM;
use control::{Arm, JointVector};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::Station;
use crate::model::{CollisionShape, Primitive};

/// The world frame's name.
pub const WORLD_FRAME: &str = "world";
/// The table's frame (at the centre of the tabletop, z up).
pub const TABLE_FRAME: &str = "table";

/// One transform of the tree: the pose of `child` in `parent`.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameTransform {
    /// Parent frame.
    pub parent: String,
    /// Child frame.
    pub child: String,
    /// Position of the child's origin in the parent frame, m.
    pub translation: [f64; 3],
    /// Rotation of the child in the parent frame, quaternion x, y, z, w.
    pub rotation: [f64; 4],
}

impl FrameTransform {
    fn new(parent: &str, child: &str, pose: &Isometry3<f64>) -> FrameTransform {
        let t = pose.translation.vector;
        let q = pose.rotation.coords;
        FrameTransform {
            parent: parent.into(),
            child: child.into(),
            translation: [t.x, t.y, t.z],
            rotation: [q.x, q.y, q.z, q.w],
        }
    }

    /// The transform as an isometry.
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.translation;
        let [qx, qy, qz, qw] = self.rotation;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz)),
        )
    }
}

/// The frame name of `link` on `arm`.
pub fn frame(arm: Arm, link: &str) -> String {
    format!("{}/{link}", side(arm))
}

fn side(arm: Arm) -> &'static str {
    match arm {
        Arm::Left => "left",
        Arm::Right => "right",
    }
}

impl Station {
    /// Both arms on their mounts and the table, as one URDF (collision geometry drawn as
    /// the visual too; the shipped models have no meshes).
    pub fn robot_description(&self) -> String {
        let mut u = String::new();
        let _ = writeln!(u, "<?xml version=\"1.0\"?>");
        let _ = writeln!(u, "<!-- The {} station, written by embodirsi from its station. -->", self.kind.name());
        let _ = writeln!(u, "<robot name=\"embodirsi_{}_station\">", self.kind.name());
        let _ = writeln!(u, "  <link name=\"{WORLD_FRAME}\"/>");
        let [hx, hy, hz] = self.table.half_extents_m;
        let _ = writeln!(
            u,
            "  <link name=\"{TABLE_FRAME}\"><visual><origin xyz=\"0 0 {}\"/><geometry><box size=\"{} {} {}\"/></geometry>\
             <material name=\"table\"><color rgba=\"0.55 0.45 0.35 1\"/></material></visual></link>",
            -hz,
            2.0 * hx,
            2.0 * hy,
            2.0 * hz
        );
        let table = Isometry3::translation(self.table.center_x_m, 0.0, 0.0);
        fixed_joint(&mut u, "table_joint", WORLD_FRAME, TABLE_FRAME, &table);
        for arm in [Arm::Left, Arm::Right] {
            self.describe_arm(&mut u, arm);
        }
        let _ = writeln!(u, "</robot>");
        u
    }

    fn describe_arm(&self, u: &mut String, arm: Arm) {
        let m = &self.model;
        for l in &m.links {
            let _ = write!(u, "  <link name=\"{}\">", frame(arm, &l.name));
            for c in &l.collisions {
                visual(u, c);
            }
            let _ = writeln!(u, "</link>");
        }
        let _ = writeln!(u, "  <link name=\"{}\"/>", frame(arm, "tcp"));
        fixed_joint(u, &frame(arm, "mount"), WORLD_FRAME, &frame(arm, &m.links[0].name), self.mount(arm));
        for (k, j) in m.joints.iter().enumerate() {
            let (parent, child) = (frame(arm, &m.links[k].name), frame(arm, &m.links[k + 1].name));
            let a = j.axis.into_inner();
            let _ = writeln!(
                u,
                "  <joint name=\"{}\" type=\"revolute\">{}<parent link=\"{parent}\"/><child link=\"{child}\"/>\
                 <axis xyz=\"{} {} {}\"/><limit lower=\"{}\" upper=\"{}\" effort=\"100\" velocity=\"{}\"/></joint>",
                frame(arm, &j.name),
                origin(&j.origin),
                a.x,
                a.y,
                a.z,
                j.lower,
                j.upper,
                j.velocity
            );
        }
        let gripper = frame(arm, &m.links[6].name);
        for (k, f) in m.fingers.iter().enumerate() {
            let a = f.axis.into_inner();
            let (lower, upper) = f.stops();
            let _ = writeln!(
                u,
                "  <joint name=\"{}\" type=\"prismatic\">{}<parent link=\"{gripper}\"/><child link=\"{}\"/>\
                 <axis xyz=\"{} {} {}\"/><limit lower=\"{lower}\" upper=\"{upper}\" effort=\"10\" velocity=\"0.1\"/></joint>",
                frame(arm, &f.name),
                origin(&f.origin),
                frame(arm, &m.links[7 + k].name),
                a.x,
                a.y,
                a.z
            );
        }
        fixed_joint(u, &frame(arm, "tcp_joint"), &gripper, &frame(arm, "tcp"), &m.tcp);
    }

    /// Every transform of [`Station::robot_description`]'s tree at joint position `q`
    /// (rad; grippers normalized, 1 = open): the table, each mount, each arm joint, each
    /// finger and each tool point. Composed from `world`, they give the links where
    /// [`crate::model::ArmModel::forward_kinematics`] on the mount puts them.
    pub fn frame_transforms(&self, q: &JointVector) -> Vec<FrameTransform> {
        let m = &self.model;
        let mut out = Vec::with_capacity(2 + 2 * (m.links.len() + 1));
        out.push(FrameTransform::new(
            WORLD_FRAME,
            TABLE_FRAME,
            &Isometry3::translation(self.table.center_x_m, 0.0, 0.0),
        ));
        for arm in [Arm::Left, Arm::Right] {
            out.push(FrameTransform::new(WORLD_FRAME, &frame(arm, &m.links[0].name), self.mount(arm)));
            let angles = Station::arm_joints(q, arm);
            for (k, (j, angle)) in m.joints.iter().zip(angles).enumerate() {
                let pose = j.origin * UnitQuaternion::from_axis_angle(&j.axis, angle);
                out.push(FrameTransform::new(&frame(arm, &m.links[k].name), &frame(arm, &m.links[k + 1].name), &pose));
            }
            let gripper = frame(arm, &m.links[6].name);
            let opening = q.arm(arm)[GRIPPER_IN_ARM];
            for (k, f) in m.fingers.iter().enumerate() {
                let slide = Translation3::from(f.axis.into_inner() * f.coordinate(opening));
                out.push(FrameTransform::new(&gripper, &frame(arm, &m.links[7 + k].name), &(f.origin * slide)));
            }
            out.push(FrameTransform::new(&gripper, &frame(arm, "tcp"), &m.tcp));
        }
        out
    }
}

fn origin(pose: &Isometry3<f64>) -> String {
    let t = pose.translation.vector;
    let (r, p, y) = pose.rotation.euler_angles();
    format!("<origin xyz=\"{} {} {}\" rpy=\"{r} {p} {y}\"/>", t.x, t.y, t.z)
}

fn fixed_joint(u: &mut String, name: &str, parent: &str, child: &str, pose: &Isometry3<f64>) {
    let _ = writeln!(
        u,
        "  <joint name=\"{name}\" type=\"fixed\">{}<parent link=\"{parent}\"/><child link=\"{child}\"/></joint>",
        origin(pose)
    );
}

/// A collision primitive as a visual (a capsule as a cylinder and two spheres: URDF
/// viewers do not all draw capsules).
fn visual(u: &mut String, c: &CollisionShape) {
    let mut one = |pose: &Isometry3<f64>, geometry: String| {
        let _ = write!(
            u,
            "<visual>{}<geometry>{geometry}</geometry><material name=\"arm\"><color rgba=\"0.8 0.8 0.82 1\"/></material></visual>",
            origin(pose)
        );
    };
    match c.primitive {
        Primitive::Cuboid { half } => {
            one(&c.origin, format!("<box size=\"{} {} {}\"/>", 2.0 * half.x, 2.0 * half.y, 2.0 * half.z))
        }
        Primitive::Cylinder { radius, half_length } => {
            one(&c.origin, format!("<cylinder radius=\"{radius}\" length=\"{}\"/>", 2.0 * half_length))
        }
        Primitive::Sphere { radius } => one(&c.origin, format!("<sphere radius=\"{radius}\"/>")),
        Primitive::Capsule { radius, half_length } => {
            one(&c.origin, format!("<cylinder radius=\"{radius}\" length=\"{}\"/>", 2.0 * half_length));
            for end in [-half_length, half_length] {
                one(&(c.origin * Translation3::new(0.0, 0.0, end)), format!("<sphere radius=\"{radius}\"/>"));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::model::ArmKind;

    /// Each frame's pose in `world`, composed down the tree.
    fn world_poses(transforms: &[FrameTransform]) -> BTreeMap<String, Isometry3<f64>> {
        let mut poses = BTreeMap::from([(WORLD_FRAME.to_string(), Isometry3::identity())]);
        for t in transforms {
            let parent = poses[&t.parent];
            poses.insert(t.child.clone(), parent * t.isometry());
        }
        poses
    }

    fn moved_station() -> Station {
        let mut s = Station::new(ArmKind::Piper).unwrap();
        s.mounts[0] = Isometry3::from_parts(
            Translation3::new(0.02, 0.35, 0.01),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 5f64.to_radians()),
        );
        s
    }

    #[test]
    fn composed_frames_put_each_tool_where_forward_kinematics_does() {
        for station in [Station::new(ArmKind::Vx300s).unwrap(), moved_station()] {
            let q =
                JointVector::from_arms([0.3, 1.1, -0.9, 0.2, 0.4, -0.5, 0.7], [-0.2, 0.9, -1.2, -0.1, 0.3, 0.6, 0.2]);
            let poses = world_poses(&station.frame_transforms(&q));
            for arm in [Arm::Left, Arm::Right] {
                let fk = station.model.forward_kinematics(&Station::arm_joints(&q, arm), q.arm(arm)[GRIPPER_IN_ARM]);
                let mount = station.mount(arm);
                let tcp = poses[&frame(arm, "tcp")];
                assert!(((mount * fk.tcp).translation.vector - tcp.translation.vector).norm() < 1e-12);
                assert!((mount * fk.tcp).rotation.angle_to(&tcp.rotation) < 1e-9);
                for (link, pose) in station.model.links.iter().zip(&fk.links) {
                    let got = poses[&frame(arm, &link.name)];
                    assert!(
                        ((mount * pose).translation.vector - got.translation.vector).norm() < 1e-12,
                        "{}",
                        link.name
                    );
                }
            }
        }
    }

    #[test]
    fn the_description_parses_as_urdf_with_every_published_frame() {
        let station = moved_station();
        let robot = urdf_rs::read_from_string(&station.robot_description()).unwrap();
        let links: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
        for t in station.frame_transforms(&station.home) {
            assert!(links.contains(&t.parent.as_str()) && links.contains(&t.child.as_str()), "{t:?}");
            let j = robot.joints.iter().find(|j| j.child.link == t.child).expect("a joint per transform");
            assert_eq!(j.parent.link, t.parent);
        }
        // The URDF's joint origins are the transforms at zero: the mount as the file says.
        let mount = robot.joints.iter().find(|j| j.name == "left/mount").unwrap();
        assert!((mount.origin.xyz.0[1] - 0.35).abs() < 1e-12);
        assert!((mount.origin.rpy.0[2] - 5f64.to_radians()).abs() < 1e-12);
    }
}
