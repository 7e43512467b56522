//! Scene objects and the table as rapier bodies.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rapier3d::prelude::*;

use super::convert::{to_pose, to_vector};
use super::hull::BoxedHull;
use super::{PhysicsState, groups};
use crate::scene::shapes::Part;
use crate::scene::{ObjectSpec, PoseSpec};

/// World pose of an object's frame (bottom-face centre) from its scene pose.
pub fn object_pose(p: &PoseSpec) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(0.0, 0.0, p.yaw),
    )
}

/// Adds the table (its top face at z = 0).
pub fn build_table(state: &mut PhysicsState, table: &crate::station::Table) -> RigidBodyHandle {
    let [hx, hy, hz] = table.half_extents_m;
    let body = state.bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(
        table.center_x_m as f32,
        0.0,
        -hz as f32,
    )));
    let collider = ColliderBuilder::cuboid(hx as f32, hy as f32, hz as f32)
        .friction(0.7)
        .collision_groups(InteractionGroups::new(groups::TABLE, Group::ALL, InteractionTestMode::And));
    state.colliders.insert_with_parent(collider, body, &mut state.bodies);
    body
}

fn shape_for(part: &Part) -> (Pose, SharedShape) {
    match *part {
        Part::Cuboid { pose, half } => {
            (to_pose(&pose), SharedShape::cuboid(half.x as f32, half.y as f32, half.z as f32))
        }
        Part::Cylinder { pose, radius, half_height } => (to_pose(&pose), prism(radius, half_height)),
        Part::Sphere { center, radius } => {
            (Pose::from_translation(to_vector(&center)), SharedShape::ball(radius as f32))
        }
        Part::Capsule { a, b, radius } => (Pose::IDENTITY, faceted_capsule(&a, &b, radius)),
        Part::Mesh { ref data } => {
            let vertices: Vec<Vector> =
                data.vertices.iter().map(|v| Vector::new(v[0] as f32, v[1] as f32, v[2] as f32)).collect();
            // Reconstructed meshes are concave in general: V-HACD splits them into convex parts.
            (Pose::IDENTITY, SharedShape::convex_decomposition(&vertices, &data.triangles))
        }
    }
}

/// Angular damping of scene objects, 1/s (a proxy for rolling resistance).
pub const OBJECT_ANGULAR_DAMPING: f32 = 1.0;

/// True for a part standing taller than twice its narrowest base width (a bottle),
/// which tips over at a small tilt: with a stabilization pass it stands on its whole base
/// (see `hull`).
pub fn tips_easily(spec: &ObjectSpec) -> bool {
    let half = spec.shape.footprint_half();
    spec.shape.height() > 4.0 * half[0].min(half[1])
}

/// Sides of the prism that stands in for a cylinder.
const CYLINDER_SIDES: usize = 16;

/// A cylinder along z as a 16-sided convex prism: polyhedral contacts give full contact
/// manifolds (a bottle standing on the table, pinched between two pads), where parry's
/// exact cylinder gives one or two points and objects pivot in the grasp.
fn prism(radius: f64, half_height: f64) -> SharedShape {
    let mut points = Vec::with_capacity(2 * CYLINDER_SIDES);
    // Vertices on the circle: the flats sit cos(pi/16) = 98 % of the radius in.
    for k in 0..CYLINDER_SIDES {
        let a = k as f64 * std::f64::consts::TAU / CYLINDER_SIDES as f64;
        for z in [-half_height, half_height] {
            points.push(Vector::new((radius * a.cos()) as f32, (radius * a.sin()) as f32, z as f32));
        }
    }
    match SharedShape::convex_hull(&points) {
        Some(s) => s,
        // A regular prism always has a hull; keep the exact cylinder as the fallback.
        None => SharedShape::cylinder(half_height as f32, radius as f32),
    }
}

/// Sides of the faceted capsule (pens, markers, vegetables).
const CAPSULE_SIDES: usize = 24;

/// A capsule from `a` to `b` as a convex hull with a 24-sided cross-section and faceted
/// caps. The exact capsule is in neutral balance on the table: the contact solver's
/// drift sets it rolling by itself within a second or two and the roll grows (a pen
/// left alone travelled 6 cm in 3 s). The flats hold it still, as a real pen's do;
/// 8 sides held it too, but markers and pens then sat differently between the pads and
/// two subtasks' demonstrations all failed (`embodirsi bench collect`); 24 keep the
/// round shape's grasps.
fn faceted_capsule(a: &nalgebra::Vector3<f64>, b: &nalgebra::Vector3<f64>, radius: f64) -> SharedShape {
    let axis = (b - a).try_normalize(1e-12).unwrap_or_else(nalgebra::Vector3::x);
    // Two unit vectors across the axis.
    let helper = if axis.z.abs() < 0.9 { nalgebra::Vector3::z() } else { nalgebra::Vector3::x() };
    let u = axis.cross(&helper).normalize();
    let v = axis.cross(&u);
    let mut points = Vec::new();
    let ring = |centre: nalgebra::Vector3<f64>, r: f64, points: &mut Vec<Vector>| {
        for k in 0..CAPSULE_SIDES {
            // Offset by half a side: a flat, not an edge, faces down along u.
            let t = (k as f64 + 0.5) * std::f64::consts::TAU / CAPSULE_SIDES as f64;
            let p = centre + (u * t.cos() + v * t.sin()) * r;
            points.push(Vector::new(p.x as f32, p.y as f32, p.z as f32));
        }
    };
    let cap = std::f64::consts::FRAC_PI_4;
    for (end, out) in [(a, -axis), (b, axis)] {
        ring(*end, radius, &mut points);
        ring(end + out * (radius * cap.sin()), radius * cap.cos(), &mut points);
        let tip = end + out * radius;
        points.push(Vector::new(tip.x as f32, tip.y as f32, tip.z as f32));
    }
    match SharedShape::convex_hull(&points) {
        Some(s) => s,
        None => SharedShape::capsule(to_vector(a), to_vector(b), radius as f32),
    }
}

/// Adds one object at `pose` (world, bottom-face centre), as one collider (a compound
/// for containers, which keeps the broad phase small) of the object's mass.
pub fn build_object(
    state: &mut PhysicsState,
    spec: &ObjectSpec,
    pose: &Isometry3<f64>,
    index: usize,
) -> RigidBodyHandle {
    let builder = if spec.fixed { RigidBodyBuilder::fixed() } else { RigidBodyBuilder::dynamic() };
    // rapier has no rolling resistance: a little angular damping stands in for it, or
    // capsules (pens, carrots) roll for ever on a flat surface.
    let body = state.bodies.insert(
        builder.pose(to_pose(pose)).angular_damping(OBJECT_ANGULAR_DAMPING).can_sleep(false).user_data(index as u128),
    );
    let mut parts: Vec<(Pose, SharedShape)> = spec.shape.parts().iter().map(shape_for).collect();
    let collider = if parts.len() == 1 {
        let (local, shape) = parts.remove(0);
        // A lone faceted capsule or prism: bounded by its cached box (see `hull`). With a
        // stabilization pass, a part that tips easily stands on its whole base (without
        // one, that base made S3-1's demonstrations fail more often).
        let settling = state.params.num_internal_stabilization_iterations > 0;
        let shape =
            if settling && tips_easily(spec) { BoxedHull::wrap_spreading(shape) } else { BoxedHull::wrap(shape) };
        ColliderBuilder::new(shape).position(local)
    } else {
        ColliderBuilder::compound(parts)
    };
    let collider = collider
        .mass(spec.mass as f32)
        .friction(spec.friction as f32)
        .collision_groups(InteractionGroups::new(groups::OBJECTS, Group::ALL, InteractionTestMode::And))
        .user_data(index as u128);
    state.colliders.insert_with_parent(collider, body, &mut state.bodies);
    body
}
