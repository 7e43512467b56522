//! Conversions between the models' f64 nalgebra types and rapier's f32 glam types.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};

/// nalgebra isometry (f64) to rapier pose (f32).
pub fn to_pose(p: &Isometry3<f64>) -> Pose {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

/// rapier pose (f32) to nalgebra isometry (f64).
pub fn to_isometry(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::new_normalize(nalgebra::Quaternion::new(r.w as f64, r.x as f64, r.y as f64, r.z as f64)),
    )
}

/// nalgebra vector (f64) to rapier vector (f32).
pub fn to_vector(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// rapier vector (f32) to nalgebra vector (f64).
pub fn from_vector(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// The rotation taking the x axis onto `axis` (rapier joints turn and slide along their local x).
pub fn x_onto(axis: &Vector3<f64>) -> UnitQuaternion<f64> {
    let a = axis.normalize();
    UnitQuaternion::rotation_between(&Vector3::x(), &a)
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI))
}
