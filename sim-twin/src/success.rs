//! Success predicates per relation: `inside` (resting within a container's interior) and
//! `on_top_of` (supported by the target, within its footprint), with the scene's tolerances.

use serde::Serialize;

use crate::scene::shapes::Interior;
use crate::scene::{Relation, TaskSpec};
use crate::twin::Twin;
use nalgebra::Vector3;

/// The verdict of a success predicate, with the evidence.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SuccessReport {
    /// Task id.
    pub task: String,
    /// True when the goal relation holds.
    pub success: bool,
    /// Why not (empty on success).
    pub reason: String,
    /// Source centre in the target's frame (m).
    pub source_in_target: [f64; 3],
    /// Source speed (m/s).
    pub source_speed: f64,
}

/// An object whose top is this far below the table top (z = 0), m, has left the table.
const FELL_OFF_DEPTH: f64 = 0.02;

/// Evaluates `task` on the twin's current state.
pub fn check(twin: &Twin, task: &TaskSpec) -> SuccessReport {
    let scene = twin.scene();
    let tol = scene.spec.success;
    let (Some(si), Some(ti)) = (scene.object_index(&task.source), scene.object_index(&task.target)) else {
        // A validated scene never gets here.
        return fail(task, "the task's objects are not in the scene", [0.0; 3], 0.0);
    };
    let target = &scene.spec.objects[ti];
    let target_pose = twin.object_pose(ti);
    let (lo, hi, center, p) = source_in_target(twin, si, ti);
    let speed = twin.object_velocity(si).norm();
    // Wholly below the table top: knocked or dropped off it (and falling, unless caught).
    if hi.z < -FELL_OFF_DEPTH {
        return fail(task, &format!("the {} fell off the table", task.source), p, speed);
    }
    if speed > tol.rest_speed {
        return fail(task, &format!("the {} is still moving ({speed:.3} m/s)", task.source), p, speed);
    }
    match task.relation {
        Relation::Inside => {
            let Some(interior) = target.shape.interior() else {
                return fail(task, "the target is not a container", p, speed);
            };
            let m = tol.inside_margin;
            let inside_xy = within_interior(&interior, p, m);
            let (bottom, top) = match interior {
                Interior::Cylinder { bottom, top, .. } | Interior::Box { bottom, top, .. } => (bottom, top),
            };
            // Long objects (a pen in a holder) may stick out: what counts is that the
            // centre is within the walls and the lowest point rests below the rim.
            let lowest = target_pose.inverse_transform_point(&nalgebra::Point3::new(center.x, center.y, lo.z)).z;
            if !inside_xy {
                fail(task, &format!("the {} is outside the {}'s walls", task.source, task.target), p, speed)
            } else if lowest < bottom - m || lowest > top - m {
                fail(task, &format!("the {} does not reach below the {}'s rim", task.source, task.target), p, speed)
            } else {
                pass(task, p, speed)
            }
        }
        Relation::OnTopOf => {
            let within = within_footprint(target, p, tol.footprint_margin);
            let top = target_pose.transform_point(&nalgebra::Point3::new(0.0, 0.0, target.shape.height())).z;
            let gap = lo.z - top;
            if !within {
                fail(task, &format!("the {} is beyond the {}'s footprint", task.source, task.target), p, speed)
            } else if gap.abs() > tol.support_gap {
                fail(task, &format!("the {} is {gap:.3} m from the {}'s top", task.source, task.target), p, speed)
            } else if !twin.objects_touch(si, ti) {
                fail(task, &format!("the {} does not rest on the {}", task.source, task.target), p, speed)
            } else {
                pass(task, p, speed)
            }
        }
    }
}

/// The source's world bounding box (min, max), its centre, and that centre in the
/// target's frame (m): the point both [`check`] and [`source_place`] score.
fn source_in_target(twin: &Twin, si: usize, ti: usize) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, [f64; 3]) {
    let (lo, hi) = twin.object_aabb(si);
    let center = (lo + hi) / 2.0;
    let local = twin.object_pose(ti).inverse_transform_point(&center.into());
    (lo, hi, center, [local.x, local.y, local.z])
}

/// Whether `p` (target frame, m) lies horizontally within a container's interior, with
/// margin `m`.
fn within_interior(interior: &Interior, p: [f64; 3], m: f64) -> bool {
    match *interior {
        Interior::Cylinder { radius, .. } => (p[0] * p[0] + p[1] * p[1]).sqrt() <= radius + m,
        Interior::Box { half_xy, .. } => p[0].abs() <= half_xy[0] + m && p[1].abs() <= half_xy[1] + m,
    }
}

/// Whether `p` (target frame, m) lies horizontally within `target`'s footprint, with
/// margin `m`.
fn within_footprint(target: &crate::scene::spec::ObjectSpec, p: [f64; 3], m: f64) -> bool {
    let half = target.shape.footprint_half();
    if target.shape.round_footprint() {
        (p[0] * p[0] + p[1] * p[1]).sqrt() <= half[0] + m
    } else {
        p[0].abs() <= half[0] + m && p[1].abs() <= half[1] + m
    }
}

/// Where `task`'s source is now, for tools that follow an episode toward the goal
/// (evaluation reports how far a failed one got).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SourcePlace {
    /// The source's lowest point, world z, m (the table top is 0).
    pub bottom_m: f64,
    /// Its centre on the table, world x and y, m.
    pub center_xy_m: [f64; 2],
    /// Whether its centre lies horizontally over the target the predicate scores it on:
    /// within a container's interior (`inside`) or the target's footprint (`on_top_of`),
    /// with the scene's margins.
    pub over_target: bool,
}

/// [`SourcePlace`] of `task` on the twin's current state (`None` for a task whose objects
/// are not in the scene, which a validated scene never has).
pub fn source_place(twin: &Twin, task: &TaskSpec) -> Option<SourcePlace> {
    let scene = twin.scene();
    let (si, ti) = (scene.object_index(&task.source)?, scene.object_index(&task.target)?);
    let target = &scene.spec.objects[ti];
    let (lo, _, center, p) = source_in_target(twin, si, ti);
    let tol = scene.spec.success;
    let over_target = match task.relation {
        Relation::Inside => target.shape.interior().is_some_and(|i| within_interior(&i, p, tol.inside_margin)),
        Relation::OnTopOf => within_footprint(target, p, tol.footprint_margin),
    };
    Some(SourcePlace { bottom_m: lo.z, center_xy_m: [center.x, center.y], over_target })
}

fn pass(task: &TaskSpec, p: [f64; 3], speed: f64) -> SuccessReport {
    SuccessReport {
        task: task.id.clone(),
        success: true,
        reason: String::new(),
        source_in_target: p,
        source_speed: speed,
    }
}

fn fail(task: &TaskSpec, reason: &str, p: [f64; 3], speed: f64) -> SuccessReport {
    SuccessReport {
        task: task.id.clone(),
        success: false,
        reason: reason.to_string(),
        source_in_target: p,
        source_speed: speed,
    }
}
