//! The planning-time validators of eq. accept (`V_mesh`, `V_view`, `V_motion`; the
//! fourth, `V_exec`, runs the program in the twin: [`crate::execute`]).
//!
//! - [`swept_object`] (`V_mesh`): the carried object's full collision shape swept
//!   (shape cast) along every 50 Hz step of the carrying segments, against the table and every other object,
//!   with narrow exemptions: what the object rests on while it lifts off (first 3 cm),
//!   neighbours it stands against (within 2 mm) during the straight lift, and the
//!   target while it descends onto or into it.
//! - [`RouteReviewer`] (`V_view`): judges the carried route; the default
//!   [`GeometricReviewer`] checks path efficiency, orientation consistency and the
//!   approach to the target. A VLM reviewer (rendered views) can implement the trait.
//! - [`motion`] (`V_motion`): the whole timed program, independently of the planner:
//!   joint and rate limits, and the arm's clearance checked densely between steps.

use control::{Arm, JointLimits};
use nalgebra::{Isometry3, Vector3};
use rapier3d::geometry::SharedShape;
use rapier3d::math::Pose;
use rapier3d::parry::query::{self, ShapeCastOptions};
use sim_twin::Twin;
use sim_twin::physics::convert::to_pose;

use crate::collision::CollisionWorld;
use crate::sequencer::{RATE_HZ, Segment, TimedProgram};

/// Which validator said no (eq. accept), for attempt logs and reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Validator {
    /// No program could be made or sequenced (grasp, reach, planning).
    Planning,
    /// The carried object's swept shape hits something.
    Mesh,
    /// The route reviewer.
    View,
    /// The timed robot program (limits, dense clearance).
    Motion,
    /// Execution in the twin.
    Exec,
}

impl Validator {
    /// Name in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Validator::Planning => "planning",
            Validator::Mesh => "mesh",
            Validator::View => "view",
            Validator::Motion => "motion",
            Validator::Exec => "exec",
        }
    }
}

/// A validator's "no", with what it saw.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}: {detail}", validator.as_str())]
pub struct Rejection {
    /// Which validator.
    pub validator: Validator,
    /// What it saw.
    pub detail: String,
}

impl Rejection {
    /// A rejection by `validator`.
    pub fn new(validator: Validator, detail: impl Into<String>) -> Rejection {
        Rejection { validator, detail: detail.into() }
    }
}

/// Tool pose (world) of `arm` at 14-joint target `v`.
fn tool_pose(twin: &Twin, arm: Arm, v: &control::JointVector) -> Isometry3<f64> {
    let q = sim_twin::Station::arm_joints(v, arm);
    twin.station().mount(arm) * twin.station().model.forward_kinematics(&q, 0.0).tcp
}

/// The carried object's planned poses (world) at every step of the carrying segments,
/// with the segment each belongs to.
pub fn carried_poses(twin: &Twin, program: &TimedProgram) -> Vec<(Segment, Isometry3<f64>)> {
    let to_object = program.tcp_in_object.inverse();
    program
        .segments
        .iter()
        .filter(|s| matches!(s.segment, Segment::Lift | Segment::Transport | Segment::Descend))
        .flat_map(|s| (s.steps.0..=s.steps.1).map(move |k| (s.segment, k)))
        .filter_map(|(segment, k)| program.steps.get(k).map(|v| (segment, tool_pose(twin, program.arm, v) * to_object)))
        .collect()
}

/// Closer than this counts as a hit, m.
pub const HIT_M: f64 = 0.0005;

/// `V_mesh`: the swept check of the carried object (see the module docs).
pub fn swept_object(
    twin: &Twin,
    world: &CollisionWorld,
    program: &TimedProgram,
    source: usize,
    target: usize,
) -> Result<(), Rejection> {
    let p = twin.physics();
    let body = &p.bodies[twin.object_body(source)];
    // The object's shapes relative to its body frame (= the object frame).
    let parts: Vec<(Pose, SharedShape)> = body
        .colliders()
        .iter()
        .map(|h| {
            let c = &p.colliders[*h];
            (c.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY), c.shared_shape().clone())
        })
        .collect();
    let object_pose = twin.object_pose(source);
    let names = &twin.scene().spec.objects;
    let source_name = names[source].name.as_str();
    let target_name = names[target].name.as_str();
    // What the object rests on or stands against at the start: exempt while it lifts
    // off (first 3 cm) and, for neighbours within 2 mm, for the whole straight lift.
    let near_at_start = |o: &crate::collision::Obstacle| {
        parts.iter().any(|(rel, shape)| {
            let at = to_pose(&object_pose) * *rel;
            query::distance(&at, shape.as_ref(), &o.pose, o.shape.as_ref()).is_ok_and(|d| (d.distance as f64) < 0.002)
        })
    };
    let near: Vec<&str> = world
        .obstacles_against(program.arm)
        .map(|(o, _)| o)
        .filter(|o| o.name != source_name && near_at_start(o))
        .map(|o| o.name.as_str())
        .collect();
    let start_z = object_pose.translation.z;
    let poses = carried_poses(twin, program);
    // Each step's motion is swept (a shape cast along its translation), so a fast
    // carry cannot step through a thin wall between two samples.
    for (k, (segment, pose)) in poses.iter().enumerate() {
        let next = poses.get(k + 1).filter(|(s, _)| s == segment).map_or(*pose, |(_, p)| *p);
        let motion = next.translation.vector - pose.translation.vector;
        let velocity = rapier3d::math::Vector::new(motion.x as f32, motion.y as f32, motion.z as f32);
        let lifting_off = *segment == Segment::Lift && pose.translation.z - start_z < 0.03;
        for (o, _) in world.obstacles_against(program.arm) {
            let name = o.name.as_str();
            let exempt = name == source_name
                || (near.contains(&name) && (lifting_off || (*segment == Segment::Lift && name != "table")))
                || (*segment == Segment::Descend && name == target_name);
            if exempt {
                continue;
            }
            let hit = parts.iter().any(|(rel, shape)| {
                let at = to_pose(pose) * *rel;
                let options = ShapeCastOptions {
                    max_time_of_impact: 1.0,
                    target_distance: HIT_M as f32,
                    stop_at_penetration: true,
                    compute_impact_geometry_on_penetration: false,
                };
                let zero = rapier3d::math::Vector::ZERO;
                match query::cast_shapes(&at, velocity, shape.as_ref(), &o.pose, zero, o.shape.as_ref(), options) {
                    Ok(cast) => cast.is_some(),
                    // No cast for this pair of shapes: the distance at the step.
                    Err(_) => query::distance(&at, shape.as_ref(), &o.pose, o.shape.as_ref())
                        .is_ok_and(|d| (d.distance as f64) < HIT_M),
                }
            });
            if hit {
                let t = pose.translation.vector;
                return Err(Rejection::new(
                    Validator::Mesh,
                    format!(
                        "the carried {source_name} hits the {name} during {segment:?} at ({:.3}, {:.3}, {:.3})",
                        t.x, t.y, t.z
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// What a route reviewer sees: the carried object's planned poses and the task's ends.
pub struct RouteReview<'a> {
    /// Object poses along lift, transport and descent (world).
    pub poses: &'a [(Segment, Isometry3<f64>)],
    /// Where the object rests before the grasp.
    pub start: Isometry3<f64>,
    /// Where it should come to rest.
    pub place: Isometry3<f64>,
}

/// `V_view`: judges a route. Out-of-process reviewers (a VLM over rendered views)
/// implement this too.
pub trait RouteReviewer: Send + Sync {
    /// `Ok` to accept, `Err(why)` to reject.
    fn review(&self, route: &RouteReview<'_>) -> Result<(), String>;
}

/// The default reviewer: geometry only.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeometricReviewer {
    /// Longest carried path as a multiple of lift + straight transfer + descent.
    pub max_detour: f64,
    /// Largest rotation beyond the start-to-place rotation, rad (wobble).
    pub max_extra_turn: f64,
    /// Largest angle of the last 3 cm of descent from the vertical, rad.
    pub max_approach_angle: f64,
}

impl Default for GeometricReviewer {
    fn default() -> Self {
        GeometricReviewer { max_detour: 2.0, max_extra_turn: 0.6, max_approach_angle: 0.5 }
    }
}

impl RouteReviewer for GeometricReviewer {
    fn review(&self, route: &RouteReview<'_>) -> Result<(), String> {
        let poses = route.poses;
        let length: f64 =
            poses.windows(2).map(|w| (w[1].1.translation.vector - w[0].1.translation.vector).norm()).sum();
        let (a, b) = (route.start.translation.vector, route.place.translation.vector);
        let lift = crate::routes::LIFT_M;
        let reference = lift + (b.xy() - a.xy()).norm() + (a.z + lift - b.z).abs();
        if length > self.max_detour * reference + 0.05 {
            return Err(format!("path efficiency: carried {length:.3} m for a {reference:.3} m transfer"));
        }
        // Every 10th step (20 cm/s x 0.2 s): the IK's 5 mrad tolerance would add up as wobble.
        let coarse: Vec<_> = poses.iter().step_by(10).chain(poses.last()).collect();
        let turned: f64 = coarse.windows(2).map(|w| w[0].1.rotation.angle_to(&w[1].1.rotation)).sum();
        let needed = route.start.rotation.angle_to(&route.place.rotation);
        if turned > needed + self.max_extra_turn {
            return Err(format!("orientation: turns {turned:.2} rad where {needed:.2} rad suffice"));
        }
        if let Some(end) = poses.last() {
            let before =
                poses.iter().rev().find(|(_, p)| (p.translation.vector - end.1.translation.vector).norm() >= 0.03);
            if let Some((_, p)) = before {
                let d: Vector3<f64> = end.1.translation.vector - p.translation.vector;
                let angle = d.angle(&-Vector3::z());
                if angle > self.max_approach_angle {
                    return Err(format!("approach: the last 3 cm come in {angle:.2} rad off the vertical"));
                }
            }
        }
        Ok(())
    }
}

/// `V_motion`: every step within the joint limits and rates, the arm clear of the scene
/// between consecutive steps (checked every 0.02 rad; the carried object and, once
/// grasped, its stale start pose are left to `V_mesh`).
pub fn motion(
    world: &CollisionWorld,
    program: &TimedProgram,
    limits: &JointLimits,
    source_name: &str,
) -> Result<(), Rejection> {
    let dt = 1.0 / RATE_HZ;
    let o = program.arm.offset();
    for (k, v) in program.steps.iter().enumerate() {
        for j in 0..control::DOF {
            let l = limits.joint(j);
            if v[j] < l.min - 1e-9 || v[j] > l.max + 1e-9 {
                return Err(Rejection::new(
                    Validator::Motion,
                    format!("step {k}: joint {j} at {:.3} outside [{:.3}, {:.3}]", v[j], l.min, l.max),
                ));
            }
            if k > 0 {
                let rate = (v[j] - program.steps[k - 1][j]).abs() / dt;
                if rate > l.velocity * 1.02 {
                    return Err(Rejection::new(
                        Validator::Motion,
                        format!("step {k}: joint {j} at {rate:.2} rad/s (limit {:.2})", l.velocity),
                    ));
                }
            }
        }
    }
    for s in &program.segments {
        if matches!(s.segment, Segment::Retreat | Segment::StandAside) {
            // The rise starts in the contact it leads out of, and standing aside moves
            // the other arm; both are checked as they are planned.
            continue;
        }
        let ignore: &[&str] = if s.segment == Segment::ToPreGrasp { &[] } else { &[source_name] };
        let margin = if s.segment == Segment::ToPreGrasp { 0.002 } else { 0.0 };
        for k in s.steps.0.max(1)..=s.steps.1 {
            let (a, b) = (&program.steps[k - 1], &program.steps[k]);
            let qa = std::array::from_fn(|j| a[o + j]);
            let qb = std::array::from_fn(|j| b[o + j]);
            let opening = a[o + 6].min(b[o + 6]);
            if !world.segment_free(program.arm, &qa, &qb, opening, ignore, margin, 0.02) {
                // Name what it meets: the nearer of the two ends' nearest obstacles.
                let nearest = [qa, qb]
                    .iter()
                    .filter_map(|q| world.nearest_obstacle(program.arm, q, opening, ignore))
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                let what = nearest.map_or("the scene".to_string(), |(name, _)| format!("the {name}"));
                return Err(Rejection::new(
                    Validator::Motion,
                    format!("the arm touches {what} during {:?} (step {k})", s.segment),
                ));
            }
        }
    }
    Ok(())
}
