//! Shape geometry: collision primitives, heights, footprints and container interiors, in the object frame.
//!
//! Every object frame sits at the centre of its bottom face, z up.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::spec::{Axis, ShapeSpec};

/// Largest extent of an object along any axis, m (a tabletop object; the table is
/// smaller than this).
pub const MAX_OBJECT_SIZE_M: f64 = 2.0;

/// Segments of a cup's wall (its cross-section is a regular polygon).
const CUP_WALL_SEGMENTS: usize = 12;

/// One convex primitive of an object, posed in the object frame (m).
#[derive(Clone, Debug, PartialEq)]
pub enum Part {
    /// A box with half extents.
    Cuboid {
        /// Pose of the box centre.
        pose: Isometry3<f64>,
        /// Half extents.
        half: Vector3<f64>,
    },
    /// A cylinder along its local z axis.
    Cylinder {
        /// Pose of the cylinder centre.
        pose: Isometry3<f64>,
        /// Radius.
        radius: f64,
        /// Half height.
        half_height: f64,
    },
    /// A sphere.
    Sphere {
        /// Centre.
        center: Vector3<f64>,
        /// Radius.
        radius: f64,
    },
    /// A triangle mesh (collides by convex decomposition).
    Mesh {
        /// The mesh, in the object frame.
        data: std::sync::Arc<super::spec::MeshData>,
    },
    /// A capsule between two points.
    Capsule {
        /// First segment end.
        a: Vector3<f64>,
        /// Second segment end.
        b: Vector3<f64>,
        /// Radius.
        radius: f64,
    },
}

/// The inside of a container, in the object frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Interior {
    /// Cylindrical cavity of this radius between heights `bottom` and `top`.
    Cylinder {
        /// Inner radius.
        radius: f64,
        /// Height of the inner bottom face.
        bottom: f64,
        /// Height of the rim.
        top: f64,
    },
    /// Box cavity with these half extents in x, y between heights `bottom` and `top`.
    Box {
        /// Inner half extents in x and y.
        half_xy: [f64; 2],
        /// Height of the inner bottom face.
        bottom: f64,
        /// Height of the rim.
        top: f64,
    },
}

fn at(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
}

impl ShapeSpec {
    /// Overall height, m.
    pub fn height(&self) -> f64 {
        match *self {
            ShapeSpec::Box { size } | ShapeSpec::Tray { size, .. } => size[2],
            ShapeSpec::Cylinder { height, .. } | ShapeSpec::Cup { height, .. } => height,
            ShapeSpec::Sphere { radius } => 2.0 * radius,
            ShapeSpec::Capsule { radius, length, axis } => match axis {
                Axis::Z => length,
                _ => 2.0 * radius,
            },
            ShapeSpec::Mesh { ref data, .. } => data.as_ref().map_or(0.0, |d| d.max[2]),
        }
    }

    /// Half extents of the footprint (bounding rectangle in x, y), m.
    pub fn footprint_half(&self) -> [f64; 2] {
        match *self {
            ShapeSpec::Box { size } | ShapeSpec::Tray { size, .. } => [size[0] / 2.0, size[1] / 2.0],
            ShapeSpec::Cylinder { radius, .. } | ShapeSpec::Cup { radius, .. } | ShapeSpec::Sphere { radius } => {
                [radius, radius]
            }
            ShapeSpec::Capsule { radius, length, axis } => match axis {
                Axis::X => [length / 2.0, radius],
                Axis::Y => [radius, length / 2.0],
                Axis::Z => [radius, radius],
            },
            ShapeSpec::Mesh { ref data, .. } => data
                .as_ref()
                .map_or([0.0; 2], |d| [d.min[0].abs().max(d.max[0].abs()), d.min[1].abs().max(d.max[1].abs())]),
        }
    }

    /// True when the footprint is round (cylinders, cups, spheres, upright capsules).
    pub fn round_footprint(&self) -> bool {
        matches!(
            self,
            ShapeSpec::Cylinder { .. }
                | ShapeSpec::Cup { .. }
                | ShapeSpec::Sphere { .. }
                | ShapeSpec::Capsule { axis: Axis::Z, .. }
        )
    }

    /// The cavity of a container; `None` for solid shapes.
    pub fn interior(&self) -> Option<Interior> {
        match *self {
            ShapeSpec::Cup { radius, height, wall } => {
                Interior::Cylinder { radius: radius - wall, bottom: wall, top: height }.into()
            }
            ShapeSpec::Tray { size, wall } => {
                Interior::Box { half_xy: [size[0] / 2.0 - wall, size[1] / 2.0 - wall], bottom: wall, top: size[2] }
                    .into()
            }
            _ => None,
        }
    }

    /// Checks sizes; returns the field name and a message when something is wrong.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        // Bounded above as well: the physics and the renderer take f32, where 1e300 is inf.
        let pos = |what: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 && v <= MAX_OBJECT_SIZE_M {
                Ok(())
            } else {
                Err((what, format!("{v} must be a length in m within (0, {MAX_OBJECT_SIZE_M}]")))
            }
        };
        match *self {
            ShapeSpec::Box { size } => size.iter().try_for_each(|v| pos("size", *v)),
            ShapeSpec::Cylinder { radius, height } => pos("radius", radius).and(pos("height", height)),
            ShapeSpec::Sphere { radius } => pos("radius", radius),
            ShapeSpec::Capsule { radius, length, .. } => {
                pos("radius", radius)?;
                pos("length", length)?;
                if length < 2.0 * radius {
                    return Err((
                        "length",
                        format!("{length} is shorter than the two caps (2 * radius = {})", 2.0 * radius),
                    ));
                }
                Ok(())
            }
            ShapeSpec::Cup { radius, height, wall } => {
                pos("radius", radius)?;
                pos("height", height)?;
                pos("wall", wall)?;
                if 2.0 * wall >= radius || wall >= height {
                    return Err(("wall", format!("{wall} leaves no cavity in radius {radius}, height {height}")));
                }
                Ok(())
            }
            ShapeSpec::Tray { size, wall } => {
                size.iter().try_for_each(|v| pos("size", *v))?;
                pos("wall", wall)?;
                if 2.0 * wall >= size[0].min(size[1]) || wall >= size[2] {
                    return Err(("wall", format!("{wall} leaves no cavity in size {size:?}")));
                }
                Ok(())
            }
            ShapeSpec::Mesh { scale, ref data, .. } => {
                if !(scale.is_finite() && scale > 0.0) {
                    return Err(("scale", format!("{scale} must be a factor > 0")));
                }
                match data {
                    None => Err(("file", "the mesh was not loaded".into())),
                    Some(mesh) => mesh.check_size().map_err(|m| ("file", m)),
                }
            }
        }
    }

    /// Convex parts making up the shape (a mesh is one `Part::Mesh`).
    pub fn parts(&self) -> Vec<Part> {
        match *self {
            ShapeSpec::Mesh { ref data, .. } => data.iter().map(|d| Part::Mesh { data: d.clone() }).collect(),
            ShapeSpec::Box { size } => {
                vec![Part::Cuboid { pose: at(0.0, 0.0, size[2] / 2.0), half: Vector3::from(size) / 2.0 }]
            }
            ShapeSpec::Cylinder { radius, height } => {
                vec![Part::Cylinder { pose: at(0.0, 0.0, height / 2.0), radius, half_height: height / 2.0 }]
            }
            ShapeSpec::Sphere { radius } => vec![Part::Sphere { center: Vector3::new(0.0, 0.0, radius), radius }],
            ShapeSpec::Capsule { radius, length, axis } => {
                let half = length / 2.0 - radius;
                let (a, b) = match axis {
                    Axis::X => (Vector3::new(-half, 0.0, radius), Vector3::new(half, 0.0, radius)),
                    Axis::Y => (Vector3::new(0.0, -half, radius), Vector3::new(0.0, half, radius)),
                    Axis::Z => (Vector3::new(0.0, 0.0, radius), Vector3::new(0.0, 0.0, length - radius)),
                };
                vec![Part::Capsule { a, b, radius }]
            }
            ShapeSpec::Cup { radius, height, wall } => {
                let mut parts =
                    vec![Part::Cylinder { pose: at(0.0, 0.0, wall / 2.0), radius, half_height: wall / 2.0 }];
                let n = CUP_WALL_SEGMENTS as f64;
                let mid = radius - wall / 2.0;
                // Chord of the polygon through the wall's mid-line, slightly long so segments overlap.
                let half_width = mid * (std::f64::consts::PI / n).tan() * 1.05;
                let wall_height = height - wall;
                for k in 0..CUP_WALL_SEGMENTS {
                    let angle = k as f64 * std::f64::consts::TAU / n;
                    let pose = Isometry3::from_parts(
                        Translation3::new(mid * angle.cos(), mid * angle.sin(), wall + wall_height / 2.0),
                        UnitQuaternion::from_euler_angles(0.0, 0.0, angle),
                    );
                    parts.push(Part::Cuboid { pose, half: Vector3::new(wall / 2.0, half_width, wall_height / 2.0) });
                }
                parts
            }
            ShapeSpec::Tray { size, wall } => {
                let [sx, sy, sz] = size;
                let wall_height = sz - wall;
                let zc = wall + wall_height / 2.0;
                vec![
                    Part::Cuboid { pose: at(0.0, 0.0, wall / 2.0), half: Vector3::new(sx / 2.0, sy / 2.0, wall / 2.0) },
                    Part::Cuboid {
                        pose: at(sx / 2.0 - wall / 2.0, 0.0, zc),
                        half: Vector3::new(wall / 2.0, sy / 2.0, wall_height / 2.0),
                    },
                    Part::Cuboid {
                        pose: at(-sx / 2.0 + wall / 2.0, 0.0, zc),
                        half: Vector3::new(wall / 2.0, sy / 2.0, wall_height / 2.0),
                    },
                    Part::Cuboid {
                        pose: at(0.0, sy / 2.0 - wall / 2.0, zc),
                        half: Vector3::new(sx / 2.0 - wall, wall / 2.0, wall_height / 2.0),
                    },
                    Part::Cuboid {
                        pose: at(0.0, -sy / 2.0 + wall / 2.0, zc),
                        half: Vector3::new(sx / 2.0 - wall, wall / 2.0, wall_height / 2.0),
                    },
                ]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn containers_have_cavities_and_solids_do_not() {
        let cup = ShapeSpec::Cup { radius: 0.04, height: 0.1, wall: 0.004 };
        assert_eq!(cup.parts().len(), 1 + CUP_WALL_SEGMENTS);
        assert!(matches!(cup.interior(), Some(Interior::Cylinder { bottom, .. }) if bottom == 0.004));
        assert!(ShapeSpec::Box { size: [0.1; 3] }.interior().is_none());
        assert!(ShapeSpec::Tray { size: [0.2, 0.1, 0.05], wall: 0.06 }.check().is_err());
        assert!(ShapeSpec::Capsule { radius: 0.01, length: 0.015, axis: Axis::X }.check().is_err());
    }
}
