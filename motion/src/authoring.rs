//! Making a subtask's waypoint program ([`crate::program`]) on the nominal scene:
//! grasp candidates screened for reach and clearance, a place pose per relation, the
//! tool waypoints tied to their anchors, each candidate checked to sequence end to end.

use control::Arm;
use nalgebra::{Isometry3, Translation3, Vector3};
use sim_twin::Twin;
use sim_twin::model::ArmModel;
use sim_twin::scene::shapes::Interior;
use sim_twin::scene::{Relation, ShapeSpec};

use crate::collision::CollisionWorld;
use crate::grasps::{self, GraspCandidate, ScreenReason};
use crate::kinematics;
use crate::program::{Anchor, Program, ProgramError, RETRACT_M, Role, Waypoint};
use crate::routes::{self, ObjectRoute};
use crate::sequencer::Sequencer;
use crate::tasks::CompiledTask;

/// The model the planner uses: the twin's arm model with its joint ranges narrowed to
/// the control loop's position limits of both arms (the limiter would clamp anything
/// beyond them).
pub fn planning_model(model: &ArmModel, limits: &control::JointLimits) -> ArmModel {
    let mut m = model.clone();
    for (j, joint) in m.joints.iter_mut().enumerate() {
        for arm in Arm::BOTH {
            let l = limits.joint(arm.offset() + j);
            joint.lower = joint.lower.max(l.min);
            joint.upper = joint.upper.min(l.max);
        }
    }
    m
}

/// Tool waypoints for a grasp and an object place pose: the pick side anchored at the
/// source, the place side at the target.
fn waypoints(
    grasp: &GraspCandidate,
    route: &ObjectRoute,
    retract_m: f64,
    source_pose: &Isometry3<f64>,
    target_pose: &Isometry3<f64>,
) -> Vec<Waypoint> {
    let mut out = Vec::new();
    let mut push = |role, anchor, tcp: Isometry3<f64>| {
        let anchor_pose = if anchor == Anchor::Source { *source_pose } else { *target_pose };
        out.push(Waypoint { role, anchor, tcp, anchor_pose });
    };
    push(Role::PreGrasp, Anchor::Source, grasp.pre_grasp(source_pose, grasps::PRE_GRASP_BACKOFF_M));
    push(Role::Grasp, Anchor::Source, grasp.tcp(source_pose));
    for (point, object) in &route.keys {
        let tcp = object * grasp.tcp_in_object;
        match point {
            routes::RoutePoint::Start => {}
            routes::RoutePoint::Lift => push(Role::Lift, Anchor::Source, tcp),
            routes::RoutePoint::Bypass => push(Role::Bypass, Anchor::Target, tcp),
            routes::RoutePoint::PrePlace => push(Role::PrePlace, Anchor::Target, tcp),
            routes::RoutePoint::Place => {
                push(Role::Place, Anchor::Target, tcp);
                let up = Isometry3::from_parts(
                    Translation3::from(tcp.translation.vector + Vector3::z() * retract_m),
                    tcp.rotation,
                );
                push(Role::Retract, Anchor::Target, up);
            }
        }
    }
    out
}

/// Height for a bypass: above every object between the source and the target (except
/// those two) by the clearance, for the object frame; `None` when nothing is in the way.
pub fn bypass_height(twin: &Twin, task: &CompiledTask, lift_z: f64) -> Option<f64> {
    let (s, t) = (twin.object_pose(task.source).translation.vector, twin.object_pose(task.target).translation.vector);
    let carried_low = {
        let (lo, _) = twin.object_aabb(task.source);
        lo.z - s.z
    };
    let mut highest: Option<f64> = None;
    for i in 0..twin.scene().spec.objects.len() {
        if i == task.source || i == task.target {
            continue;
        }
        let (lo, hi) = twin.object_aabb(i);
        // In the corridor (10 cm either side of the straight line, in plan view)?
        let c = (lo + hi) / 2.0;
        let (a, b) = (s.xy(), t.xy());
        let ab = b - a;
        let u = ((c.xy() - a).dot(&ab) / ab.norm_squared().max(1e-9)).clamp(0.0, 1.0);
        let off = (c.xy() - (a + ab * u)).norm() - 0.5 * (hi.xy() - lo.xy()).norm();
        if off < 0.10 {
            highest = Some(highest.map_or(hi.z, |h: f64| h.max(hi.z)));
        }
    }
    let need = highest? + routes::BYPASS_CLEARANCE_M - carried_low;
    (need > lift_z).then_some(need)
}

/// The heights a program comes down to its place from and leaves it by.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Approach {
    /// Pre-place [`routes::PRE_PLACE_M`] and retract [`RETRACT_M`] above the place.
    Nominal,
    /// Pre-place and retract [`routes::LOWER_PRE_PLACES_M`] above it, highest first: for
    /// a place near the edge of the arm's workspace (a tool that reaches the place cannot
    /// always rise 8 cm more with the same orientation).
    Lowered,
}

impl Approach {
    /// Both, the nominal first.
    pub const ALL: [Approach; 2] = [Approach::Nominal, Approach::Lowered];

    /// (pre-place, retract) heights above the place pose, m, in the order tried.
    fn heights(self) -> Vec<(f64, f64)> {
        match self {
            Approach::Nominal => vec![(routes::PRE_PLACE_M, RETRACT_M)],
            Approach::Lowered => routes::LOWER_PRE_PLACES_M.iter().map(|h| (*h, *h)).collect(),
        }
    }
}

/// Makes the program of `task` on `twin` as it is (the nominal scene) with one of
/// `approaches`: the first of [`make_programs_with`].
pub fn make_program(
    twin: &Twin,
    model: &ArmModel,
    world: &CollisionWorld,
    task: &CompiledTask,
    approaches: &[Approach],
) -> Result<Program, ProgramError> {
    make_programs_with(twin, model, world, task, 1, approaches).map(|mut v| v.remove(0))
}

/// [`make_programs_with`] with every approach.
pub fn make_programs(
    twin: &Twin,
    model: &ArmModel,
    world: &CollisionWorld,
    task: &CompiledTask,
    max: usize,
) -> Result<Vec<Program>, ProgramError> {
    make_programs_with(twin, model, world, task, max, &Approach::ALL)
}

/// Up to `max` programs of `task` on `twin` as it is, each with another grasp: screens
/// grasps for the task's arm, finds the place poses, and keeps each grasp for which
/// every key waypoint is reachable with a place pose or one of its bounded adjustments
/// (pick and place checked jointly: the object-relative grasp is the same at both) and
/// the whole program sequences from the arm's current joints. Every grasp is tried at
/// one approach height before any at the next: a grasp that fits the nominal approach
/// beats a better-scored one that needs a lowered one.
pub fn make_programs_with(
    twin: &Twin,
    model: &ArmModel,
    world: &CollisionWorld,
    task: &CompiledTask,
    max: usize,
    approaches: &[Approach],
) -> Result<Vec<Program>, ProgramError> {
    let arm = task.arm;
    let near = [0.0, 1.5, -1.5, 0.0, 0.8, 0.0];
    let (screened, reasons) = grasps::screen(twin, model, world, arm, task.source, &near, 12);
    if screened.is_empty() {
        return Err(ProgramError::NoGrasp { task: task.id.clone(), reasons: count(&reasons) });
    }
    let spec = &twin.scene().spec;
    let (source, target) = (&spec.objects[task.source], &spec.objects[task.target]);
    let (source_pose, target_pose) = (twin.object_pose(task.source), twin.object_pose(task.target));
    let (places, upright) =
        routes::place_poses(&source.shape, &source_pose, task.relation, &target.shape, &target_pose);
    let shift = place_slack(&source.shape, &target.shape, task.relation, upright);
    let adjustments: Vec<Isometry3<f64>> = places.iter().flat_map(|p| routes::place_adjustments(p, shift)).collect();
    let to_base = twin.station().mount(arm).inverse();
    let heights: Vec<(f64, f64)> = approaches.iter().flat_map(|a| a.heights()).collect();
    let sequencer =
        Sequencer { model, world, mount: *twin.station().mount(arm), home: Sequencer::start_pose(twin, arm), seed: 0 };
    let q_now = sim_twin::Station::arm_joints(&twin.measured_state().position, arm);
    let mut out = Vec::new();
    let mut used = vec![false; screened.len()];
    for (pre_place, retract) in &heights {
        for (s, used) in screened.iter().zip(used.iter_mut()) {
            if out.len() >= max {
                return Ok(out);
            }
            if *used {
                continue;
            }
            for adjusted in &adjustments {
                // The place pose decides most candidates: solve it first, from the lift.
                let place_tcp = adjusted * s.grasp.tcp_in_object;
                let Some(q_place) = kinematics::solve_quick(model, &(to_base * place_tcp), &s.q[2]) else { continue };
                let bypass = bypass_height(twin, task, source_pose.translation.z + s.grasp.lift);
                let route = ObjectRoute::new(source_pose, *adjusted, s.grasp.lift, *pre_place, bypass);
                let wps = waypoints(&s.grasp, &route, *retract, &source_pose, &target_pose);
                let mut q = q_place;
                let reachable =
                    wps.iter().skip(3).all(|w| match kinematics::solve_quick(model, &(to_base * w.tcp), &q) {
                        Some(next) => {
                            q = next;
                            true
                        }
                        None => false,
                    });
                if !reachable {
                    continue;
                }
                // The whole program must sequence (straight approach, lift, carry, descent).
                let program = Program { task: task.clone(), arm, grasp: s.grasp.clone(), upright, waypoints: wps };
                if sequencer.sequence(twin, &program, &q_now).is_ok() {
                    out.push(program);
                    *used = true;
                    break;
                }
            }
        }
    }
    if !out.is_empty() {
        return Ok(out);
    }
    Err(ProgramError::NoPlace { task: task.id.clone(), grasps: screened.len(), adjustments: adjustments.len() })
}

/// How far (m) a place may shift and still keep the relation: the room left between the
/// object and the container's walls (5 mm kept), or 40 % of the support's half width;
/// between 5 mm and 4 cm.
pub fn place_slack(source: &ShapeSpec, target: &ShapeSpec, relation: Relation, upright: bool) -> f64 {
    let [sx, sy] = source.footprint_half();
    let room = match (relation, target.interior()) {
        (Relation::Inside, Some(Interior::Box { half_xy, .. })) if !upright => {
            half_xy[0].min(half_xy[1]) - sx.min(sy) - 0.005
        }
        (Relation::Inside, Some(Interior::Box { half_xy, .. })) => {
            half_xy[0].min(half_xy[1]) - source.height() / 2.0 - 0.005
        }
        (Relation::Inside, Some(Interior::Cylinder { radius, .. })) if !upright => radius - sx.max(sy) - 0.005,
        (Relation::Inside, Some(Interior::Cylinder { radius, .. })) => radius - source.height() / 2.0 - 0.005,
        _ => 0.4 * target.footprint_half()[0].min(target.footprint_half()[1]),
    };
    room.clamp(0.005, 0.04)
}

/// "unreachable x3, collides x1".
fn count(reasons: &[ScreenReason]) -> String {
    let mut counts: Vec<(ScreenReason, usize)> = Vec::new();
    for r in reasons {
        match counts.iter_mut().find(|(k, _)| k == r) {
            Some((_, n)) => *n += 1,
            None => counts.push((*r, 1)),
        }
    }
    counts.iter().map(|(r, n)| format!("{} x{n}", r.as_str())).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn a_regrounded_waypoint_follows_its_moved_anchor_exactly() {
        let anchor =
            Isometry3::from_parts(Translation3::new(0.3, 0.2, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3));
        let tcp = Isometry3::from_parts(
            Translation3::new(0.31, 0.21, 0.05),
            UnitQuaternion::from_euler_angles(3.1, 0.1, 0.2),
        );
        let w = Waypoint { role: Role::Grasp, anchor: Anchor::Source, tcp, anchor_pose: anchor };
        let moved = Isometry3::from_parts(
            Translation3::new(0.34, 0.15, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, -0.2),
        );
        let now = w.reground(&moved);
        // The tool keeps its pose relative to the object.
        let before = anchor.inverse() * tcp;
        let after = moved.inverse() * now;
        assert!((before.translation.vector - after.translation.vector).norm() < 1e-12);
        assert!(before.rotation.angle_to(&after.rotation) < 1e-12);
        // An anchor that did not move leaves the waypoint where it was.
        let same = w.reground(&anchor);
        assert!((same.translation.vector - tcp.translation.vector).norm() < 1e-12);
    }
}
