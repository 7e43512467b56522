//! URDF to [`ArmModel`]: the chain of six revolute joints, two prismatic fingers and the `tcp` link.

use std::path::Path;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use super::{ArmModel, CollisionShape, FingerJoint, LinkModel, Primitive, RevoluteJoint};
use crate::error::{Result, TwinError};

/// Largest length, offset or angle magnitude a robot description may hold (m or rad):
/// an arm fits in this, and the physics takes f32, where 1e300 is inf.
pub const MAX_MAGNITUDE: f64 = 10.0;

/// Largest link mass, kg, and inertia term, kg m^2.
pub const MAX_LINK_MASS_KG: f64 = 100.0;

fn bounded(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite() && v.abs() <= MAX_MAGNITUDE)
}

/// An `<origin>`, checked: finite and within [`MAX_MAGNITUDE`].
fn pose(p: &urdf_rs::Pose, path: &Path, field: impl FnOnce() -> String) -> Result<Isometry3<f64>> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, ya] = p.rpy.0;
    if !bounded(&[x, y, z, r, pi, ya]) {
        return Err(TwinError::invalid(
            path,
            field(),
            format!("xyz {:?} rpy {:?}: every value must be finite and within +-{MAX_MAGNITUDE}", p.xyz.0, p.rpy.0),
        ));
    }
    // URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z.
    Ok(Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, pi, ya)))
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

fn link_model(link: &urdf_rs::Link, path: &Path) -> Result<LinkModel> {
    let field = |f: &str| format!("link.{}.{f}", link.name);
    let i = &link.inertial;
    let mass = i.mass.value;
    if !(mass.is_finite() && (0.0..=MAX_LINK_MASS_KG).contains(&mass)) {
        return Err(TwinError::invalid(
            path,
            field("inertial.mass"),
            format!("{mass} is not a mass in kg within [0, {MAX_LINK_MASS_KG}]"),
        ));
    }
    let inertia = Vector3::new(i.inertia.ixx, i.inertia.iyy, i.inertia.izz);
    if !finite(inertia.as_slice()) || inertia.iter().any(|v| !(0.0..=MAX_LINK_MASS_KG).contains(v)) {
        return Err(TwinError::invalid(
            path,
            field("inertial.inertia"),
            format!("diagonal terms must be finite and within [0, {MAX_LINK_MASS_KG}]"),
        ));
    }
    let mut collisions = Vec::new();
    for (k, c) in link.collision.iter().enumerate() {
        let positive = |v: f64, what: &str| -> Result<f64> {
            if v.is_finite() && v > 0.0 && v <= MAX_MAGNITUDE {
                Ok(v)
            } else {
                Err(TwinError::invalid(
                    path,
                    field(&format!("collision[{k}].{what}")),
                    format!("{v} must be within (0, {MAX_MAGNITUDE}] m"),
                ))
            }
        };
        let primitive = match &c.geometry {
            urdf_rs::Geometry::Box { size } => {
                let [x, y, z] = size.0;
                Primitive::Cuboid {
                    half: Vector3::new(positive(x, "box.size")?, positive(y, "box.size")?, positive(z, "box.size")?)
                        / 2.0,
                }
            }
            urdf_rs::Geometry::Cylinder { radius, length } => Primitive::Cylinder {
                radius: positive(*radius, "cylinder.radius")?,
                half_length: positive(*length, "cylinder.length")? / 2.0,
            },
            urdf_rs::Geometry::Capsule { radius, length } => Primitive::Capsule {
                radius: positive(*radius, "capsule.radius")?,
                half_length: positive(*length, "capsule.length")? / 2.0,
            },
            urdf_rs::Geometry::Sphere { radius } => Primitive::Sphere { radius: positive(*radius, "sphere.radius")? },
            urdf_rs::Geometry::Mesh { filename, .. } => {
                return Err(TwinError::invalid(
                    path,
                    field(&format!("collision[{k}].geometry")),
                    format!(
                        "mesh `{filename}`: the twin takes primitive collision geometry (box, cylinder, capsule, sphere)"
                    ),
                ));
            }
        };
        let origin = pose(&c.origin, path, || field(&format!("collision[{k}].origin")))?;
        collisions.push(CollisionShape { origin, primitive });
    }
    let [cx, cy, cz] = i.origin.xyz.0;
    if !bounded(&[cx, cy, cz]) {
        return Err(TwinError::invalid(
            path,
            field("inertial.origin"),
            format!("must be finite and within +-{MAX_MAGNITUDE} m"),
        ));
    }
    Ok(LinkModel { name: link.name.clone(), mass, center_of_mass: Vector3::new(cx, cy, cz), inertia, collisions })
}

fn axis(j: &urdf_rs::Joint, path: &Path) -> Result<Unit<Vector3<f64>>> {
    let [x, y, z] = j.axis.xyz.0;
    let v = Vector3::new(x, y, z);
    if !finite(v.as_slice()) || v.norm() < 1e-9 {
        return Err(TwinError::invalid(path, format!("joint.{}.axis", j.name), "the axis must be a non-zero vector"));
    }
    Ok(Unit::new_normalize(v))
}

/// The single link no joint has as its child.
fn root_link<'r>(robot: &'r urdf_rs::Robot, path: &Path) -> Result<&'r urdf_rs::Link> {
    for j in &robot.joints {
        for (end, name) in [("parent", &j.parent.link), ("child", &j.child.link)] {
            if !robot.links.iter().any(|l| &l.name == name) {
                return Err(TwinError::invalid(
                    path,
                    format!("joint.{}.{end}", j.name),
                    format!("no link named `{name}`"),
                ));
            }
        }
    }
    let children: Vec<&str> = robot.joints.iter().map(|j| j.child.link.as_str()).collect();
    let roots: Vec<&urdf_rs::Link> = robot.links.iter().filter(|l| !children.contains(&l.name.as_str())).collect();
    let [root] = roots.as_slice() else {
        return Err(TwinError::invalid(path, "link", format!("expected one root link, found {}", roots.len())));
    };
    Ok(root)
}

fn link<'r>(robot: &'r urdf_rs::Robot, j: &urdf_rs::Joint, path: &Path) -> Result<&'r urdf_rs::Link> {
    robot.links.iter().find(|l| l.name == j.child.link).ok_or_else(|| {
        TwinError::invalid(path, format!("joint.{}.child", j.name), format!("no link named `{}`", j.child.link))
    })
}

/// The six revolute arm joints from the root, one out of each link, and the links they
/// move (appended to `links`). Returns the joints and the last link's name (the gripper).
fn arm_chain(
    robot: &urdf_rs::Robot,
    root: &urdf_rs::Link,
    links: &mut Vec<LinkModel>,
    path: &Path,
) -> Result<(Vec<RevoluteJoint>, String)> {
    let mut joints = Vec::new();
    let mut current = root.name.clone();
    for k in 0..6 {
        let next: Vec<&urdf_rs::Joint> = robot
            .joints
            .iter()
            .filter(|j| {
                j.parent.link == current
                    && matches!(j.joint_type, urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous)
            })
            .collect();
        let [j] = next.as_slice() else {
            return Err(TwinError::invalid(
                path,
                format!("link.{current}"),
                format!(
                    "expected one revolute joint out of this link (arm joint {} of 6), found {}",
                    k + 1,
                    next.len()
                ),
            ));
        };
        let (lower, upper) = match j.joint_type {
            urdf_rs::JointType::Continuous => (-std::f64::consts::PI, std::f64::consts::PI),
            _ => (j.limit.lower, j.limit.upper),
        };
        if !bounded(&[lower, upper]) || lower > upper || !(j.limit.velocity.is_finite() && j.limit.velocity >= 0.0) {
            return Err(TwinError::invalid(
                path,
                format!("joint.{}.limit", j.name),
                format!(
                    "lower ({lower}) must not exceed upper ({upper}), both within +-{MAX_MAGNITUDE} rad, and the \
                     velocity ({}) must be finite and >= 0",
                    j.limit.velocity
                ),
            ));
        }
        let child = link(robot, j, path)?;
        joints.push(RevoluteJoint {
            name: j.name.clone(),
            origin: pose(&j.origin, path, || format!("joint.{}.origin", j.name))?,
            axis: axis(j, path)?,
            lower,
            upper,
            velocity: j.limit.velocity,
        });
        links.push(link_model(child, path)?);
        current = child.name.clone();
    }
    Ok((joints, current))
}

/// The two prismatic finger joints on the gripper link, and their links (appended to
/// `links`).
fn finger_pair(
    robot: &urdf_rs::Robot,
    gripper: &str,
    links: &mut Vec<LinkModel>,
    path: &Path,
) -> Result<[FingerJoint; 2]> {
    let finger_joints: Vec<&urdf_rs::Joint> = robot
        .joints
        .iter()
        .filter(|j| j.parent.link == gripper && matches!(j.joint_type, urdf_rs::JointType::Prismatic))
        .collect();
    let [f0, f1] = finger_joints.as_slice() else {
        return Err(TwinError::invalid(
            path,
            format!("link.{gripper}"),
            format!("expected two prismatic finger joints on the gripper link, found {}", finger_joints.len()),
        ));
    };
    let finger = |f: &urdf_rs::Joint, links: &mut Vec<LinkModel>| -> Result<FingerJoint> {
        let (lo, hi) = (f.limit.lower, f.limit.upper);
        if !bounded(&[lo, hi]) || lo >= hi {
            return Err(TwinError::invalid(
                path,
                format!("joint.{}.limit", f.name),
                format!("lower ({lo}) must be below upper ({hi})"),
            ));
        }
        // Closed is the end of the travel nearer zero, open the farther one.
        let (closed, open) = if lo.abs() <= hi.abs() { (lo, hi) } else { (hi, lo) };
        links.push(link_model(link(robot, f, path)?, path)?);
        let origin = pose(&f.origin, path, || format!("joint.{}.origin", f.name))?;
        Ok(FingerJoint { name: f.name.clone(), origin, axis: axis(f, path)?, closed, open })
    };
    let first = finger(f0, links)?;
    Ok([first, finger(f1, links)?])
}

pub(super) fn parse(text: &str, path: &Path) -> Result<ArmModel> {
    let robot = urdf_rs::read_from_string(text)
        .map_err(|e| TwinError::Parse { path: path.into(), message: format!("invalid URDF: {e}") })?;
    let root = root_link(&robot, path)?;
    let mut links = vec![link_model(root, path)?];
    let (joints, gripper) = arm_chain(&robot, root, &mut links, path)?;
    let fingers = finger_pair(&robot, &gripper, &mut links, path)?;
    let tcp = robot
        .joints
        .iter()
        .find(|j| {
            j.child.link == "tcp" && j.parent.link == gripper && matches!(j.joint_type, urdf_rs::JointType::Fixed)
        })
        .ok_or_else(|| {
            TwinError::invalid(
                path,
                "link.tcp",
                format!("no fixed joint from `{gripper}` to a link named `tcp` (the point between the finger pads)"),
            )
        })?;
    let tcp = pose(&tcp.origin, path, || format!("joint.{}.origin", tcp.name))?;
    Ok(ArmModel { name: robot.name.clone(), links, joints, fingers, tcp })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ArmKind;

    #[test]
    fn shipped_models_load() {
        for kind in [ArmKind::Piper, ArmKind::Vx300s] {
            let m = kind.load().unwrap();
            assert_eq!(m.joints.len(), 6);
            assert_eq!(m.links.len(), 9);
            assert!(m.fingers.iter().all(|f| f.open.abs() > f.closed.abs()));
        }
        let piper = ArmKind::Piper.load().unwrap();
        assert_eq!(piper.joints[2].name, "joint3");
        assert_eq!((piper.joints[2].lower, piper.joints[2].upper), (-2.967, 0.0));
        assert_eq!(piper.fingers[0].coordinate(1.0), -0.038);
    }

    #[test]
    fn values_f32_cannot_hold_are_refused_naming_the_field() {
        let piper = ArmKind::Piper.urdf_text();
        let huge = piper.replacen(r#"<origin xyz="-0.0098 0 0.041"/>"#, r#"<origin xyz="1e300 0 0.041"/>"#, 1);
        let err = ArmModel::from_urdf_str(&huge, Path::new("huge.urdf")).unwrap_err().to_string();
        assert!(err.contains("within +-10"), "{err}");
        let nan = piper.replacen(r#"<origin xyz="0 0 0.06"/>"#, r#"<origin xyz="NaN 0 0.06"/>"#, 1);
        assert!(ArmModel::from_urdf_str(&nan, Path::new("nan.urdf")).is_err());
        let box_at = piper.find("<box size=\"").expect("the Piper has box collisions") + "<box size=\"".len();
        let first_value = piper[box_at..].find(' ').unwrap() + box_at;
        let big_box = format!("{}1e300{}", &piper[..box_at], &piper[first_value..]);
        let err = ArmModel::from_urdf_str(&big_box, Path::new("box.urdf")).unwrap_err().to_string();
        assert!(err.contains("box.size") && err.contains("(0, 10]"), "{err}");
    }

    #[test]
    fn malformed_urdf_names_the_file_and_joint() {
        let text = ArmKind::Piper.urdf_text().replace(r#"lower="-2.967" upper="0""#, r#"lower="0.5" upper="-0.5""#);
        let err = ArmModel::from_urdf_str(&text, Path::new("bad.urdf")).unwrap_err().to_string();
        assert!(err.starts_with("bad.urdf: joint.joint3.limit: lower (0.5) must not exceed upper (-0.5)"), "{err}");
        let err = ArmModel::from_urdf_str("<robot name=\"x\"><link", Path::new("cut.urdf")).unwrap_err().to_string();
        assert!(err.starts_with("cut.urdf: invalid URDF"), "{err}");
        let text = ArmKind::Vx300s.urdf_text().replace("name=\"tcp\"", "name=\"tool\"");
        let err = ArmModel::from_urdf_str(&text, Path::new("dangling.urdf")).unwrap_err().to_string();
        assert_eq!(err, "dangling.urdf: joint.tcp_joint.child: no link named `tcp`");
        let text = text.replace("link=\"tcp\"", "link=\"tool\"");
        let err = ArmModel::from_urdf_str(&text, Path::new("no_tcp.urdf")).unwrap_err().to_string();
        assert!(err.starts_with("no_tcp.urdf: link.tcp: no fixed joint"), "{err}");
    }
}
