//! Grasp candidates (the CPU stand-in for GraspGen): per object shape, top-down, side
//! and rim grasps in the object's frame, each tilted through a fixed set of approach
//! angles, screened for quality (the jaws span the part, the pads clear the table),
//! endpoint reachability (IK at pre-grasp, grasp and lift) and collision clearance (the
//! part may touch the open pads at the grasp, never the palm).
//!
//! A candidate is a tool pose relative to the object (`tcp_in_object`), so it follows
//! the object wherever a reset or a slip puts it (eq. recovery_grasp transports it).

use control::Arm;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use sim_twin::Twin;
use sim_twin::model::ArmModel;
use sim_twin::scene::{Axis, ShapeSpec};

use crate::collision::CollisionWorld;
use crate::kinematics;

pub mod mesh;

/// Widest part the open jaws span, m (Piper: two 38 mm strokes, less 2 mm a side).
pub const MAX_SPAN_M: f64 = 0.072;
/// Height of the finger pads' lower edge below the tool point, m.
pub const PAD_DEPTH_M: f64 = 0.025;
/// How far the palm's face sits behind the tool point along the approach, m.
pub const PALM_BEHIND_TCP_M: f64 = 0.03;
/// How far the pre-grasp backs off along the approach, m.
pub const PRE_GRASP_BACKOFF_M: f64 = 0.10;
/// Straight lift after closing, m.
pub const LIFT_M: f64 = 0.14;
/// The lower lift a part lying on its side is also tried with, after [`LIFT_M`], m: it
/// lies 3-4 cm high, and the arm nearest it (S3's left arm, 30 cm behind a knocked-over
/// bottle) reaches no straight-down tool pose more than 12-16 cm above the table there;
/// the route then rises on its way to the place.
pub const LYING_LIFT_M: f64 = 0.08;

/// Which way the fingers come at the part.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspKind {
    /// From above, the jaws across the part's narrow side.
    TopDown,
    /// From the side (tall parts), the jaws across it horizontally.
    Side,
    /// Pinching the wall of a container that is too wide to span.
    Rim,
}

/// One grasp of one object.
#[derive(Clone, Debug, PartialEq)]
pub struct GraspCandidate {
    /// The kind.
    pub kind: GraspKind,
    /// Tool pose in the object's frame (origin at the bottom-face centre): tool z is the
    /// approach direction, tool x the finger travel.
    pub tcp_in_object: Isometry3<f64>,
    /// Width the jaws close on, m.
    pub span: f64,
    /// Score in (0, 1]: higher is better (straighter approach, more centred).
    pub quality: f64,
    /// How far the object is lifted straight up after the close, m: [`LIFT_M`], or for a
    /// part lying on its side also [`LYING_LIFT_M`].
    pub lift: f64,
}

impl GraspCandidate {
    /// The tool pose in the world for the object at `object_pose` (eq. recovery_grasp:
    /// the nominal grasp carried to where the object is now).
    pub fn tcp(&self, object_pose: &Isometry3<f64>) -> Isometry3<f64> {
        object_pose * self.tcp_in_object
    }

    /// The pre-grasp: the grasp backed off along its approach by `backoff` m.
    pub fn pre_grasp(&self, object_pose: &Isometry3<f64>, backoff: f64) -> Isometry3<f64> {
        let at = self.tcp(object_pose);
        let approach = at.rotation * Vector3::z();
        Isometry3::from_parts(Translation3::from(at.translation.vector - approach * backoff), at.rotation)
    }
}

/// A tool orientation approaching along world -z with the fingers along horizontal
/// `travel`, tilted by `tilt` rad about the travel (towards a side approach), then by
/// `cross` rad about the horizontal axis across it.
pub fn approach_rotation(travel: &Vector3<f64>, tilt: f64, cross: f64) -> UnitQuaternion<f64> {
    let x = Vector3::new(travel.x, travel.y, 0.0).normalize();
    let z = UnitQuaternion::from_axis_angle(&Unit::new_normalize(x), tilt) * Vector3::new(0.0, 0.0, -1.0);
    let y = z.cross(&x);
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z])));
    UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(-x.y, x.x, 0.0)), cross) * r
}

/// Tilts about the finger travel, rad, straightest first.
pub const TILTS: [f64; 13] = [0.0, 0.25, -0.25, 0.5, -0.5, 0.75, -0.75, 1.0, -1.0, 1.25, -1.25, 1.5, -1.5];
/// Tilts across it, rad.
pub const CROSS_TILTS: [f64; 5] = [0.0, 0.3, -0.3, 0.6, -0.6];

/// Half the horizontal gap, m, between the open jaws' pads of a grasp from above tilted
/// `cross` rad across the finger travel: the tilt lowers one jaw's tip towards the part
/// (each pad's inner face sits at the full stroke, `MAX_SPAN_M / 2 + 2 mm`, and reaches
/// [`PAD_DEPTH_M`] past the tool point).
pub fn open_half_gap(cross: f64) -> f64 {
    (MAX_SPAN_M / 2.0 + 0.002) * cross.cos() - PAD_DEPTH_M * cross.abs().sin()
}

/// A grasp point and finger travel in the object frame, before tilting.
struct Base {
    kind: GraspKind,
    point: Vector3<f64>,
    travel: Vector3<f64>,
    span: f64,
    centred: f64,
}

/// The untilted grasps of a shape, best first.
fn bases(shape: &ShapeSpec) -> Vec<Base> {
    let h = shape.height();
    let half = shape.footprint_half();
    // The tool point high enough that the pads clear the table, inside the part.
    let grip_z = |h: f64| {
        if h > 0.14 {
            0.6 * h
        } else if h > 0.06 {
            h - 0.03
        } else {
            (h / 2.0).max(PAD_DEPTH_M + 0.002)
        }
    };
    let along = |k: usize| if k == 0 { Vector3::x() } else { Vector3::y() };
    let mut out = Vec::new();
    match *shape {
        ShapeSpec::Cup { radius, wall, height } if 2.0 * radius > MAX_SPAN_M => {
            // Too wide to span: pinch the rim (cups) at eight places around it.
            for k in 0..8 {
                let a = k as f64 * std::f64::consts::FRAC_PI_4;
                let radial = Vector3::new(a.cos(), a.sin(), 0.0);
                out.push(Base {
                    kind: GraspKind::Rim,
                    point: radial * (radius - wall / 2.0) + Vector3::z() * (height - 0.012),
                    travel: radial,
                    span: wall.max(0.004),
                    centred: 1.0 - 0.02 * k as f64,
                });
            }
        }
        // A reconstruction: its own cross-sections, not its bounding box.
        ShapeSpec::Mesh { data: Some(ref m), .. } => out = mesh::bases(m, grip_z),
        ShapeSpec::Tray { size, wall } => {
            // Pinch the middle of each wall, the long walls first.
            for (k, (axis, sign)) in [(1, 1.0), (1, -1.0), (0, 1.0), (0, -1.0)].into_iter().enumerate() {
                let normal = along(axis) * sign;
                out.push(Base {
                    kind: GraspKind::Rim,
                    point: normal * (size[axis] / 2.0 - wall / 2.0) + Vector3::z() * (size[2] - 0.012),
                    travel: normal,
                    span: wall,
                    centred: 1.0 - 0.05 * k as f64,
                });
            }
        }
        _ => {
            let round = shape.round_footprint();
            // Tall parts, and upright round ones taller than wide (bottles), are held
            // from the side at mid height; the rest from above.
            let side = h > 0.14 || (round && h > 3.0 * half[0]);
            let z = if side && h <= 0.14 { 0.5 * h } else { grip_z(h) };
            let kind = if side { GraspKind::Side } else { GraspKind::TopDown };
            // Jaws across the narrow side first; across the long side if it fits.
            let narrow = if half[0] <= half[1] { 0 } else { 1 };
            for (rank, axis) in [narrow, 1 - narrow].into_iter().enumerate() {
                let span = 2.0 * half[axis];
                if span > MAX_SPAN_M || (round && rank == 1) {
                    continue;
                }
                // Along a long part (half length over 6 cm): the centre, then 2 cm to either
                // side. A shorter one (a 9 cm chili) held 2 cm off centre pivots out of the pads.
                let long = 1 - axis;
                let slide = if half[long] > 0.06 { vec![0.0, 0.02, -0.02] } else { vec![0.0] };
                for (i, s) in slide.into_iter().enumerate() {
                    out.push(Base {
                        kind,
                        point: Vector3::z() * z + along(long) * s,
                        travel: along(axis),
                        span,
                        centred: 1.0 - 0.1 * rank as f64 - 0.05 * i as f64,
                    });
                }
            }
            if let ShapeSpec::Capsule { axis: Axis::Z, .. } | ShapeSpec::Cylinder { .. } = shape {
                // Upright and round: any finger direction; four more.
                for k in 1..4 {
                    let a = k as f64 * std::f64::consts::FRAC_PI_4;
                    out.push(Base {
                        kind,
                        point: Vector3::z() * z,
                        travel: Vector3::new(a.cos(), a.sin(), 0.0),
                        span: 2.0 * half[0],
                        centred: 0.95,
                    });
                }
                if side && h <= 0.14 && 2.0 * half[0] <= MAX_SPAN_M {
                    // A bottle the arm can only reach from the side at a steep downward
                    // tilt meets the palm before the pads: then from above, the pads on
                    // its upper part. First with the palm's face 5 mm below its top (held
                    // low, for approaches tilted well towards the side, where the palm
                    // passes beside it); then clear of it, by 5 mm (straight down) and
                    // 15 mm (the palm's corners dip as the approach tilts). Screening keeps
                    // the palm out of the part.
                    for (i, clear) in [-0.005, 0.005, 0.015].into_iter().enumerate() {
                        for k in 0..4 {
                            let a = k as f64 * std::f64::consts::FRAC_PI_4;
                            out.push(Base {
                                kind: GraspKind::TopDown,
                                point: Vector3::z() * (h - PALM_BEHIND_TCP_M + clear).max(PAD_DEPTH_M + 0.002),
                                travel: Vector3::new(a.cos(), a.sin(), 0.0),
                                span: 2.0 * half[0],
                                centred: 0.9 - 0.01 * k as f64 - 0.05 * i as f64,
                            });
                        }
                    }
                }
            }
        }
    }
    out
}

/// Tilt from upright beyond which a round part counts as lying on its side, rad.
pub const LYING_TILT_RAD: f64 = std::f64::consts::FRAC_PI_4;
/// Height of the tool point above a lying round part's axis, m: the pads, reaching
/// [`PAD_DEPTH_M`] below it, close on the widest section, 1.1 cm clear of the table
/// for a 28 mm radius, with the palm 1 cm over the part's top.
pub const LYING_GRIP_ABOVE_AXIS_M: f64 = 0.008;

/// Radius and length (m) of a round part that stands on its end: a cylinder or an
/// upright capsule.
pub fn round_part(shape: &ShapeSpec) -> Option<(f64, f64)> {
    match *shape {
        ShapeSpec::Cylinder { radius, height } => Some((radius, height)),
        ShapeSpec::Capsule { radius, length, axis: Axis::Z } => Some((radius, length)),
        _ => None,
    }
}

/// True when `shape` at `pose` is a round part lying on its side (its axis more than
/// [`LYING_TILT_RAD`] from vertical): a bottle the policy knocked over.
pub fn lies_on_side(shape: &ShapeSpec, pose: &Isometry3<f64>) -> bool {
    round_part(shape).is_some() && (pose.rotation * Vector3::z()).z < LYING_TILT_RAD.cos()
}

/// The untilted grasps of a round part lying on its side at `pose`, best first: from
/// above, the jaws across its axis, at its middle and then 2 cm to either side along a
/// long part (the stored grasps of the upright part, carried to it by eq.
/// recovery_grasp, come at it from below or along its axis).
fn lying_bases(shape: &ShapeSpec, pose: &Isometry3<f64>) -> Vec<Base> {
    let Some((radius, length)) = round_part(shape) else { return Vec::new() };
    if 2.0 * radius > MAX_SPAN_M {
        return Vec::new();
    }
    // World up in the object frame, and its part across the axis (the object's z).
    let up = pose.rotation.inverse() * Vector3::z();
    let Some(up_across) = Vector3::new(up.x, up.y, 0.0).try_normalize(1e-9) else { return Vec::new() };
    let travel = Vector3::z().cross(&up_across);
    let slide = if length / 2.0 > 0.06 { vec![0.0, 0.02, -0.02] } else { vec![0.0] };
    slide
        .into_iter()
        .enumerate()
        .map(|(i, s)| Base {
            kind: GraspKind::TopDown,
            point: Vector3::z() * (length / 2.0 + s) + up_across * LYING_GRIP_ABOVE_AXIS_M,
            travel,
            span: 2.0 * radius,
            centred: 1.0 - 0.05 * i as f64,
        })
        .collect()
}

/// Every candidate of object `shape` at `object_pose`: each base grasp in both finger
/// directions, through the tilts, best first. Not yet screened for reach or clearance.
/// A round part lying on its side has grasps of its own ([`lies_on_side`]).
pub fn candidates(shape: &ShapeSpec, object_pose: &Isometry3<f64>) -> Vec<GraspCandidate> {
    let mut out = Vec::new();
    let mut all = Vec::new();
    if lies_on_side(shape, object_pose) {
        // Its own grasps first; the upright part's, carried to it, after them.
        // Each with the full lift, then with the lower one.
        for lift in [LIFT_M, LYING_LIFT_M] {
            all.extend(lying_bases(shape, object_pose).into_iter().map(|b| (b, lift)));
        }
    }
    all.extend(bases(shape).into_iter().map(|b| (b, LIFT_M)));
    for (base, lift) in all {
        for flip in [1.0, -1.0] {
            let world_travel = object_pose.rotation * (base.travel * flip);
            let world_point = object_pose * Point3::from(base.point);
            for cross in CROSS_TILTS {
                if base.kind == GraspKind::TopDown && open_half_gap(cross) < base.span / 2.0 + 0.001 {
                    // The lower jaw's tip would come down on the part, not beside it.
                    continue;
                }
                for tilt in TILTS {
                    let tilt = if base.kind == GraspKind::Side { tilt.signum() * (1.5 - tilt.abs()) } else { tilt };
                    let world = Isometry3::from_parts(
                        Translation3::from(world_point.coords),
                        approach_rotation(&world_travel, tilt, cross),
                    );
                    // Straight approaches score best; a flipped wrist a little less; a lower
                    // lift after every full one.
                    let straight = if base.kind == GraspKind::Side { 1.5 - tilt.abs() } else { tilt.abs() };
                    let low = if lift < LIFT_M { 0.4 } else { 1.0 };
                    let quality =
                        low * base.centred * (1.0 - 0.25 * straight - 0.3 * cross.abs()) * (1.0 - 0.01 * (1.0 - flip));
                    out.push(GraspCandidate {
                        kind: base.kind,
                        tcp_in_object: object_pose.inverse() * world,
                        span: base.span,
                        quality: quality.max(1e-3),
                        lift,
                    });
                }
            }
        }
    }
    out.sort_by(|a, b| b.quality.total_cmp(&a.quality));
    out
}

/// A candidate that passed screening, with its solved joint configurations.
#[derive(Clone, Debug, PartialEq)]
pub struct ScreenedGrasp {
    /// The grasp.
    pub grasp: GraspCandidate,
    /// Joint angles at the pre-grasp, grasp and lift poses, rad.
    pub q: [[f64; 6]; 3],
}

/// Why a candidate was screened out (counted per reason for reports).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ScreenReason {
    /// The pads would go below the table.
    PadsBelowTable,
    /// No IK solution at the pre-grasp, grasp or lift pose.
    Unreachable,
    /// The arm collides at the pre-grasp, grasp or lift pose.
    Collides,
}

impl ScreenReason {
    /// Name in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            ScreenReason::PadsBelowTable => "pads_below_table",
            ScreenReason::Unreachable => "unreachable",
            ScreenReason::Collides => "collides",
        }
    }
}

/// Screens candidates of object `index` for `arm` in order and returns the first
/// `want` that pass, each with its IK solutions from `near` (rad) on `model` (the
/// planning model: the loop's joint limits).
pub fn screen(
    twin: &Twin,
    model: &ArmModel,
    world: &CollisionWorld,
    arm: Arm,
    index: usize,
    near: &[f64; 6],
    want: usize,
) -> (Vec<ScreenedGrasp>, Vec<ScreenReason>) {
    let spec = &twin.scene().spec.objects[index];
    let pose = twin.object_pose(index);
    let station = twin.station();
    let to_base = station.mount(arm).inverse();
    let mut passed = Vec::new();
    let mut rejected = Vec::new();
    for grasp in candidates(&spec.shape, &pose) {
        if passed.len() >= want {
            break;
        }
        let at = grasp.tcp(&pose);
        let pad_low = at.translation.vector.z - PAD_DEPTH_M * (at.rotation * Vector3::z()).dot(&-Vector3::z()).max(0.0);
        if pad_low < 0.0 {
            rejected.push(ScreenReason::PadsBelowTable);
            continue;
        }
        let lift =
            Isometry3::from_parts(Translation3::from(at.translation.vector + Vector3::z() * grasp.lift), at.rotation);
        let poses = [grasp.pre_grasp(&pose, PRE_GRASP_BACKOFF_M), at, lift];
        let mut q = [[0.0; 6]; 3];
        let mut from = *near;
        let mut reached = true;
        for (k, p) in poses.iter().enumerate() {
            match kinematics::solve_quick(model, &(to_base * p), &from) {
                Some(s) => {
                    q[k] = s;
                    from = s;
                }
                None => {
                    reached = false;
                    break;
                }
            }
        }
        if !reached {
            rejected.push(ScreenReason::Unreachable);
            continue;
        }
        // The object itself may touch the open fingers at the grasp, not the palm.
        let own = [spec.name.as_str()];
        let free = world.clearance(arm, &q[0], 1.0, &[]) > 0.003
            && world.clearance(arm, &q[1], 1.0, &own) > 0.0
            && world.palm_clearance(arm, &q[1], 1.0, &spec.name) > 0.0
            && world.clearance(arm, &q[2], 0.0, &own) > 0.0;
        if !free {
            rejected.push(ScreenReason::Collides);
            continue;
        }
        passed.push(ScreenedGrasp { grasp, q });
    }
    (passed, rejected)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lying_marker_is_grasped_across_its_axis_from_above_first() {
        let shape = ShapeSpec::Capsule { radius: 0.009, length: 0.13, axis: Axis::X };
        let c = candidates(&shape, &Isometry3::identity());
        let best = &c[0];
        assert_eq!(best.kind, GraspKind::TopDown);
        let travel = best.tcp_in_object.rotation * Vector3::x();
        assert!(travel.y.abs() > 0.999, "fingers across the axis: {travel:?}");
        let approach = best.tcp_in_object.rotation * Vector3::z();
        assert!((approach + Vector3::z()).norm() < 1e-9, "straight down: {approach:?}");
        assert!((best.span - 0.018).abs() < 1e-12);
    }

    #[test]
    fn a_wide_cup_is_pinched_at_its_rim_and_a_too_wide_box_has_no_grasp_across_its_long_side() {
        let cup = ShapeSpec::Cup { radius: 0.08, height: 0.06, wall: 0.004 };
        assert!(candidates(&cup, &Isometry3::identity()).iter().all(|g| g.kind == GraspKind::Rim));
        let slab = ShapeSpec::Box { size: [0.05, 0.2, 0.03] };
        for g in candidates(&slab, &Isometry3::identity()) {
            assert!(g.span <= MAX_SPAN_M, "{g:?}");
        }
    }

    #[test]
    fn a_bottle_is_grasped_from_above_with_the_palm_clear_of_its_top_and_the_jaws_beside_it() {
        let bottle = ShapeSpec::Cylinder { radius: 0.028, height: 0.13 };
        let from_above: Vec<_> =
            candidates(&bottle, &Isometry3::identity()).into_iter().filter(|g| g.kind == GraspKind::TopDown).collect();
        // Straight down with the palm's face 5 mm above the top.
        assert!(from_above.iter().any(|g| {
            let approach = g.tcp_in_object.rotation * Vector3::z();
            let palm_z = g.tcp_in_object.translation.z + PALM_BEHIND_TCP_M;
            (approach + Vector3::z()).norm() < 1e-9 && (palm_z - 0.135).abs() < 1e-9
        }));
        // Tilted across the travel, the lower jaw's tip comes down on a part this wide
        // (56 mm in a 76 mm jaw) from 0.3 rad on: no such candidate.
        assert!(open_half_gap(0.0) > 0.028 + 0.001 && open_half_gap(0.3) < 0.028 + 0.001);
        for g in &from_above {
            let cross = (g.tcp_in_object.rotation * Vector3::x()).z.abs().asin();
            assert!(cross < 0.25, "tilted {cross:.2} rad across the travel: {g:?}");
        }
    }

    #[test]
    fn a_bottle_lying_on_its_side_is_grasped_from_above_across_its_middle_first() {
        let bottle = ShapeSpec::Cylinder { radius: 0.028, height: 0.13 };
        // Knocked over towards +x and rolled a little about its axis: its bottom face's
        // centre at the radius above the table, its axis along world +x.
        let lying = Isometry3::from_parts(
            Translation3::new(0.3, 0.28, 0.028),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2)
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4),
        );
        assert!(lies_on_side(&bottle, &lying) && !lies_on_side(&bottle, &Isometry3::translation(0.3, 0.28, 0.0)));
        let c = candidates(&bottle, &lying);
        let best = c[0].tcp(&lying);
        assert_eq!(c[0].kind, GraspKind::TopDown);
        let approach = best.rotation * Vector3::z();
        assert!((approach + Vector3::z()).norm() < 1e-9, "straight down: {approach:?}");
        let travel = best.rotation * Vector3::x();
        assert!(travel.x.abs() < 1e-9 && travel.z.abs() < 1e-9, "across the axis, level: {travel:?}");
        // Over the middle of the axis, 8 mm above it: the pads close on the widest section.
        let at = best.translation.vector;
        assert!((at - Vector3::new(0.3 + 0.065, 0.28, 0.028 + LYING_GRIP_ABOVE_AXIS_M)).norm() < 1e-9, "{at:?}");
        assert!((c[0].span - 0.056).abs() < 1e-12);
        // The full lift first; each also with the lower lift, after every full one.
        assert_eq!(c[0].lift, LIFT_M);
        let first_low = c.iter().position(|g| g.lift == LYING_LIFT_M).unwrap();
        let n_lying = lying_bases(&bottle, &lying).len() * 2 * TILTS.len();
        assert!(c[..first_low].iter().filter(|g| g.lift == LIFT_M).count() >= n_lying, "{first_low}");
        // The upright bottle's own grasps are still there, after these.
        let upright = candidates(&bottle, &Isometry3::identity());
        assert!(upright.iter().all(|g| g.lift == LIFT_M));
        assert_eq!(c.len(), upright.len() + n_lying * 2);
        // And an upright bottle's candidates are what they were: the side grasp first.
        assert_eq!(upright[0].kind, GraspKind::Side);
    }

    #[test]
    fn a_candidate_follows_its_object() {
        let shape = ShapeSpec::Box { size: [0.05, 0.1, 0.04] };
        let here = Isometry3::translation(0.3, 0.1, 0.0);
        let g = &candidates(&shape, &here)[0];
        let moved =
            Isometry3::from_parts(Translation3::new(0.35, 0.0, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7));
        let a = g.tcp(&here);
        let b = g.tcp(&moved);
        let rel_a = here.inverse() * a;
        let rel_b = moved.inverse() * b;
        assert!((rel_a.translation.vector - rel_b.translation.vector).norm() < 1e-12);
        assert!(rel_a.rotation.angle_to(&rel_b.rotation) < 1e-12);
    }
}
