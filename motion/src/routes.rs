//! Object routes (paper appendix B.2): the carried object's poses from where it rests to
//! where it is let go — lift, an optional bypass above everything in the way, pre-place
//! and place — densified so that consecutive poses differ by at most
//! [`MAX_STEP_M`] and [`MAX_TURN_RAD`], and the grasp carried along them by eq.
//! grasp_projection: `T_g^j = T_o^j (T_o^0)^-1 T_g^0`.
//!
//! Routes are planned in object space before a grasp is chosen, so one route serves every
//! grasp candidate; pick and place are repaired jointly by bounded SE(3) adjustments of
//! the place pose ([`place_adjustments`]) that keep the object-relative grasp.

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use sim_twin::scene::shapes::Interior;
use sim_twin::scene::{Relation, ShapeSpec};

use crate::grasps;

/// Largest translation between consecutive route poses, m.
pub const MAX_STEP_M: f64 = 0.01;
/// Largest rotation between consecutive route poses, rad.
pub const MAX_TURN_RAD: f64 = 0.05;
/// Height of the object above its rest pose after the lift, m.
pub const LIFT_M: f64 = 0.14;
/// Height of the pre-place pose above the place pose, m.
pub const PRE_PLACE_M: f64 = 0.08;
/// Lower pre-places, m, tried in order when the arm cannot reach [`PRE_PLACE_M`] above a
/// place pose: near the edge of its workspace (the Piper over S3's can, 44 cm out) a tool
/// that reaches the place cannot rise 8 cm more with the same orientation. 3 cm still
/// brings the object straight down over the opening.
pub const LOWER_PRE_PLACES_M: [f64; 2] = [0.05, 0.03];
/// Clearance the bypass keeps above the highest obstacle, m.
pub const BYPASS_CLEARANCE_M: f64 = 0.04;

/// What a route pose is for (the execution checks look at the object at some of them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RoutePoint {
    /// Where the object rests before the grasp.
    Start,
    /// Straight above the start.
    Lift,
    /// The bypass above the obstacles (when the straight transport would hit one).
    Bypass,
    /// Straight above the place pose.
    PrePlace,
    /// Where the object is let go.
    Place,
}

/// The route's key poses (world frame, the object's frame: bottom-face centre).
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectRoute {
    /// Key poses in order, each with its role.
    pub keys: Vec<(RoutePoint, Isometry3<f64>)>,
}

impl ObjectRoute {
    /// The route from `start` to `place` through a lift `lift_m` (m, [`LIFT_M`] unless
    /// the grasp says otherwise) and a pre-place `pre_place_m` (m) straight above the
    /// place, and through a bypass at `bypass_z` (m, the object frame's height) when given.
    pub fn new(
        start: Isometry3<f64>,
        place: Isometry3<f64>,
        lift_m: f64,
        pre_place_m: f64,
        bypass_z: Option<f64>,
    ) -> ObjectRoute {
        let up = |p: &Isometry3<f64>, dz: f64| {
            Isometry3::from_parts(Translation3::from(p.translation.vector + Vector3::z() * dz), p.rotation)
        };
        let lift = up(&start, lift_m);
        let pre = up(&place, pre_place_m);
        let mut keys = vec![(RoutePoint::Start, start), (RoutePoint::Lift, lift)];
        if let Some(z) = bypass_z.filter(|z| *z > lift.translation.z.max(pre.translation.z)) {
            // Rise over the lift, cross at height, come down over the pre-place.
            let at = |p: &Isometry3<f64>, r: UnitQuaternion<f64>| {
                Isometry3::from_parts(Translation3::new(p.translation.x, p.translation.y, z), r)
            };
            keys.push((RoutePoint::Bypass, at(&lift, lift.rotation)));
            keys.push((RoutePoint::Bypass, at(&pre, pre.rotation)));
        }
        keys.push((RoutePoint::PrePlace, pre));
        keys.push((RoutePoint::Place, place));
        ObjectRoute { keys }
    }

    /// The pose of one role (the first of it).
    pub fn key(&self, which: RoutePoint) -> Option<&Isometry3<f64>> {
        self.keys.iter().find(|(k, _)| *k == which).map(|(_, p)| p)
    }

    /// Dense poses from key `from` to key `to` (indices into `keys`, both included).
    pub fn densify(&self, from: usize, to: usize) -> Vec<Isometry3<f64>> {
        let mut out = vec![self.keys[from].1];
        for w in self.keys[from..=to].windows(2) {
            out.extend(densify_segment(&w[0].1, &w[1].1).into_iter().skip(1));
        }
        out
    }
}

/// `a` to `b` in equal steps of at most [`MAX_STEP_M`] and [`MAX_TURN_RAD`] (both ends included).
pub fn densify_segment(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Vec<Isometry3<f64>> {
    let d = (b.translation.vector - a.translation.vector).norm();
    let turn = a.rotation.angle_to(&b.rotation);
    let n = ((d / MAX_STEP_M).max(turn / MAX_TURN_RAD).ceil() as usize).max(1);
    (0..=n).map(|k| a.lerp_slerp(b, k as f64 / n as f64)).collect()
}

/// Eq. grasp_projection: the tool poses that keep `tcp_in_object` along `object_poses`.
pub fn project_grasp(object_poses: &[Isometry3<f64>], tcp_in_object: &Isometry3<f64>) -> Vec<Isometry3<f64>> {
    object_poses.iter().map(|o| o * tcp_in_object).collect()
}

/// Where the object may be let go for `relation` on `target` (shape, pose), best first:
/// centred over the target, its bottom just above the support (on top of) or above the
/// rim (inside), keeping its orientation. A long object going into a container narrower
/// than it is turned upright instead (returned `true`): stood up about the horizontal
/// axis across it, either way round and a little short of vertical, its lowest point
/// 1 cm above the rim.
pub fn place_poses(
    source: &ShapeSpec,
    source_pose: &Isometry3<f64>,
    relation: Relation,
    target: &ShapeSpec,
    target_pose: &Isometry3<f64>,
) -> (Vec<Isometry3<f64>>, bool) {
    let top = target_pose.translation.vector.z + target.height();
    let centre = target_pose * Point3::new(0.0, 0.0, 0.0);
    let [hx, hy] = source.footprint_half();
    let long = hx.max(hy);
    let rotation = source_pose.rotation;
    let axis_local = if hx >= hy { Vector3::x() } else { Vector3::y() };
    let axis_world = rotation * axis_local;
    // Lying flat fits a box-shaped container whose inner length takes the object with
    // 4 mm to spare at each end: its long axis then turns onto the container's.
    let fits_flat = match target.interior() {
        Some(Interior::Box { half_xy, .. }) => {
            let (inner_long, along_x) = if half_xy[0] >= half_xy[1] { (half_xy[0], true) } else { (half_xy[1], false) };
            (long + 0.004 <= inner_long).then_some(along_x)
        }
        Some(Interior::Cylinder { radius, .. }) => (long + 0.004 <= radius).then_some(true),
        None => Some(true),
    };
    let upright = relation == Relation::Inside && fits_flat.is_none();
    if upright {
        let across = Unit::new_normalize(Vector3::new(-axis_world.y, axis_world.x, 0.0));
        // Half the thickness across the long axis (the object frame is at its bottom).
        let thick = source.height() / 2.0;
        let centre_local = Vector3::new(0.0, 0.0, thick);
        let poses = [FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2 - 0.2, -(FRAC_PI_2 - 0.2), FRAC_PI_2 - 0.35, -(FRAC_PI_2 - 0.35)]
            .iter()
            .map(|turn| {
                let turned = UnitQuaternion::from_axis_angle(&across, *turn) * rotation;
                // The end that points down goes over the opening's centre, 1 cm above the rim.
                let axis = turned * axis_local;
                let down = if axis.z < 0.0 { axis } else { -axis };
                let end = Vector3::new(centre.x, centre.y, top + 0.01 + thick);
                let want_centre = end - down * (long - thick);
                Isometry3::from_parts(Translation3::from(want_centre - turned * centre_local), turned)
            })
            .collect();
        return (poses, true);
    }
    // Into a box: as the object lies if it fits so, and turned onto the container's
    // long axis (the shorter way round) as the alternative or the only way.
    let mut rotations = vec![rotation];
    if let (Relation::Inside, Some(along_x), Some(Interior::Box { half_xy, .. })) =
        (relation, fits_flat, target.interior())
    {
        let container = target_pose.rotation * if along_x { Vector3::x() } else { Vector3::y() };
        let mut turn = container.y.atan2(container.x) - axis_world.y.atan2(axis_world.x);
        while turn > FRAC_PI_2 {
            turn -= std::f64::consts::PI;
        }
        while turn < -FRAC_PI_2 {
            turn += std::f64::consts::PI;
        }
        let turned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn) * rotation;
        // Does it fit as it lies? Its long axis in the container's frame.
        let a = target_pose.rotation.inverse() * axis_world;
        let short = hx.min(hy);
        let fits_as_is = a.x.abs() * long + a.y.abs() * short + 0.004 <= half_xy[0]
            && a.y.abs() * long + a.x.abs() * short + 0.004 <= half_xy[1];
        if fits_as_is {
            rotations.push(turned);
        } else {
            rotations = vec![turned];
        }
    }
    let gap = match relation {
        Relation::Inside => 0.015,
        Relation::OnTopOf => 0.006,
    };
    let poses = rotations
        .into_iter()
        .map(|r| match lying_middle(source, &r) {
            // A bottle lying on its side: its middle over the centre, its lowest side
            // `gap` above the support (its frame is at one end, not underneath).
            Some((middle, below)) => {
                let want = Vector3::new(centre.x, centre.y, top + gap + below);
                Isometry3::from_parts(Translation3::from(want - r * middle), r)
            }
            None => Isometry3::from_parts(Translation3::new(centre.x, centre.y, top + gap), r),
        })
        .collect();
    (poses, false)
}

/// For a round part lying on its side at `rotation` ([`grasps::lies_on_side`]): the
/// middle of its axis in its own frame, and how far its lowest point is below that
/// middle, m. `None` for anything else (its frame is then at the bottom of its footprint).
fn lying_middle(shape: &ShapeSpec, rotation: &UnitQuaternion<f64>) -> Option<(Vector3<f64>, f64)> {
    if !grasps::lies_on_side(shape, &Isometry3::from_parts(Translation3::identity(), *rotation)) {
        return None;
    }
    let (radius, length) = grasps::round_part(shape)?;
    let up = (rotation * Vector3::z()).z.abs();
    // The end circles' lowest points; a capsule's caps are spheres about their centres.
    let below = match shape {
        ShapeSpec::Capsule { .. } => (length / 2.0 - radius) * up + radius,
        _ => length / 2.0 * up + radius * (1.0 - up * up).sqrt(),
    };
    Some((Vector3::z() * (length / 2.0), below))
}

/// Bounded SE(3) adjustments of a place pose, smallest first: planar shifts of up to
/// `max_shift` m and turns about the vertical of up to 0.6 rad (the repaired pose keeps
/// the object-relative grasp; the caller re-projects it).
pub fn place_adjustments(place: &Isometry3<f64>, max_shift: f64) -> Vec<Isometry3<f64>> {
    let mut out = Vec::new();
    let shifts = [0.0, 0.5, 1.0].map(|f| f * max_shift);
    for yaw in [0.0, 0.3, -0.3, 0.6, -0.6] {
        for (i, s) in shifts.iter().enumerate() {
            let dirs: &[(f64, f64)] =
                if i == 0 { &[(0.0, 0.0)] } else { &[(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] };
            for (dx, dy) in dirs {
                let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
                let t = place.translation.vector + Vector3::new(dx * s, dy * s, 0.0);
                out.push(Isometry3::from_parts(Translation3::from(t), turn * place.rotation));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn densified_routes_bound_every_step() {
        let a = Isometry3::translation(0.3, 0.2, 0.0);
        let b = Isometry3::from_parts(
            Translation3::new(0.45, -0.1, 0.05),
            UnitQuaternion::from_euler_angles(1.2, 0.0, 0.4),
        );
        let route = ObjectRoute::new(a, b, LIFT_M, PRE_PLACE_M, Some(0.3));
        let dense = route.densify(0, route.keys.len() - 1);
        assert_eq!(dense.first(), Some(&a));
        assert_eq!(dense.last(), Some(&b));
        for w in dense.windows(2) {
            assert!((w[1].translation.vector - w[0].translation.vector).norm() <= MAX_STEP_M + 1e-12);
            assert!(w[0].rotation.angle_to(&w[1].rotation) <= MAX_TURN_RAD + 1e-9);
        }
        assert!(route.key(RoutePoint::Bypass).is_some());
    }

    #[test]
    fn the_projected_grasp_keeps_its_object_relative_pose() {
        let grasp =
            Isometry3::from_parts(Translation3::new(0.0, 0.01, 0.03), UnitQuaternion::from_euler_angles(3.1, 0.2, 0.0));
        let route = ObjectRoute::new(
            Isometry3::translation(0.3, 0.2, 0.0),
            Isometry3::translation(0.4, 0.0, 0.06),
            LIFT_M,
            PRE_PLACE_M,
            None,
        );
        let objects = route.densify(0, route.keys.len() - 1);
        for (o, g) in objects.iter().zip(project_grasp(&objects, &grasp)) {
            let rel = o.inverse() * g;
            assert!((rel.translation.vector - grasp.translation.vector).norm() < 1e-12);
            assert!(rel.rotation.angle_to(&grasp.rotation) < 1e-12);
        }
    }

    #[test]
    fn a_pen_goes_into_a_holder_upright_with_its_lower_end_above_the_rim() {
        let pen = ShapeSpec::Capsule { radius: 0.006, length: 0.14, axis: sim_twin::scene::Axis::X };
        let holder = ShapeSpec::Cup { radius: 0.04, height: 0.1, wall: 0.004 };
        let (places, upright) = place_poses(
            &pen,
            &Isometry3::translation(0.25, 0.08, 0.0),
            Relation::Inside,
            &holder,
            &Isometry3::translation(0.43, 0.08, 0.0),
        );
        assert!(upright);
        let place = places[0];
        let axis = place.rotation * Vector3::x();
        assert!(axis.z.abs() > 0.999, "long axis vertical: {axis:?}");
        // Vertical: the centre straight above the holder's centre, the lower end 1 cm above the rim.
        let centre = place * Point3::new(0.0, 0.0, 0.006);
        assert!((centre.x - 0.43).abs() < 1e-9 && (centre.y - 0.08).abs() < 1e-9);
        assert!((centre.z - 0.07 - 0.11).abs() < 1e-9, "{centre:?}");
        // A pen that fits a box lies down in it, turned onto the box's long axis.
        let tray = ShapeSpec::Tray { size: [0.1, 0.18, 0.05], wall: 0.005 };
        let (flat, upright) =
            place_poses(&pen, &Isometry3::identity(), Relation::Inside, &tray, &Isometry3::translation(0.4, 0.0, 0.0));
        assert!(!upright);
        assert!(((flat[0].rotation * Vector3::x()).y.abs() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_bottle_lying_on_its_side_is_put_on_a_shelf_lying_with_its_middle_over_the_centre() {
        let bottle = ShapeSpec::Cylinder { radius: 0.028, height: 0.13 };
        let shelf = ShapeSpec::Box { size: [0.16, 0.32, 0.1] };
        let lying = Isometry3::from_parts(
            Translation3::new(0.3, 0.28, 0.028),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), FRAC_PI_2),
        );
        let shelf_at = Isometry3::translation(0.46, 0.2, 0.0);
        let (places, upright) = place_poses(&bottle, &lying, Relation::OnTopOf, &shelf, &shelf_at);
        assert!(!upright);
        let place = places[0];
        assert!(place.rotation.angle_to(&lying.rotation) < 1e-12, "it keeps lying as it was");
        // The axis' middle over the shelf's centre, the bottle's lowest side 6 mm above its top.
        let middle = place * Point3::new(0.0, 0.0, 0.065);
        assert!((middle.x - 0.46).abs() < 1e-9 && (middle.y - 0.2).abs() < 1e-9, "{middle:?}");
        assert!((middle.z - 0.028 - 0.106).abs() < 1e-9, "{middle:?}");
        // Standing, it is placed by its bottom face as before.
        let (standing, _) =
            place_poses(&bottle, &Isometry3::translation(0.3, 0.28, 0.0), Relation::OnTopOf, &shelf, &shelf_at);
        assert!((standing[0].translation.vector - Vector3::new(0.46, 0.2, 0.106)).norm() < 1e-9);
    }
}
