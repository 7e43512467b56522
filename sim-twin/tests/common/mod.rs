//! Test support: a scripted pick-and-place from IK waypoints, so that each subtask can be
//! solved in the twin without a planner (the planner lives in `motion`).
#![allow(dead_code)]

use control::{Arm, JointCommand, JointVector, Robot};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sim_twin::Twin;
use sim_twin::model::IkOptions;
use sim_twin::scene::{Relation, ShapeSpec, TaskSpec};
use sim_twin::twin::PHYSICS_DT_S;

/// Commands `target` and steps the twin for `seconds`, moving linearly in joint space from the current target.
pub fn move_to(twin: &mut Twin, from: &mut JointVector, to: JointVector, seconds: f64) {
    let steps = (seconds / PHYSICS_DT_S).ceil() as usize;
    for k in 1..=steps {
        let alpha = k as f64 / steps as f64;
        let s = alpha * alpha * (3.0 - 2.0 * alpha);
        twin.write_command(&JointCommand::position(from.lerp(&to, s))).unwrap();
        twin.step();
    }
    *from = to;
}

/// Holds `target` until the arm joints track it within 5 mrad, for at most `seconds`.
pub fn settle(twin: &mut Twin, target: JointVector, seconds: f64) {
    twin.write_command(&JointCommand::position(target)).unwrap();
    for _ in 0..(seconds / PHYSICS_DT_S).ceil() as usize {
        let s = twin.read_state().unwrap();
        let worst = (0..14).filter(|j| j % 7 != 6).map(|j| (s.position[j] - target[j]).abs()).fold(0.0, f64::max);
        if worst < 0.005 {
            return;
        }
        twin.step();
    }
}

/// Holds `target` for `seconds`.
pub fn hold(twin: &mut Twin, target: JointVector, seconds: f64) {
    twin.write_command(&JointCommand::position(target)).unwrap();
    for _ in 0..(seconds / PHYSICS_DT_S).ceil() as usize {
        twin.step();
    }
}

/// A tool pose at `p` (world) approaching from above with the fingers travelling along
/// horizontal `travel`, tilted by `tilt.0` (rad) about the travel direction (towards a
/// side grasp; the fingers still close horizontally) and then by `tilt.1` about the
/// horizontal axis across it.
pub fn top_down(p: Vector3<f64>, travel: Vector3<f64>, tilt: (f64, f64)) -> Isometry3<f64> {
    let x = Vector3::new(travel.x, travel.y, 0.0).normalize();
    let z = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(x), tilt.0) * Vector3::new(0.0, 0.0, -1.0);
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let across = nalgebra::Unit::new_normalize(Vector3::new(-x.y, x.x, 0.0));
    let r = UnitQuaternion::from_axis_angle(&across, tilt.1) * UnitQuaternion::from_rotation_matrix(&r);
    Isometry3::from_parts(Translation3::from(p), r)
}

/// Which arm serves a point: the one on its side.
pub fn arm_for(y: f64) -> Arm {
    if y >= 0.0 { Arm::Left } else { Arm::Right }
}

/// Joint angles of `arm` putting the tool at `world` pose, tried from `near` first, then
/// from fixed pseudo-random seeds.
pub fn try_solve(twin: &Twin, arm: Arm, world: &Isometry3<f64>, near: &[f64; 6]) -> Option<[f64; 6]> {
    let station = twin.station();
    let local = station.mount(arm).inverse() * world;
    let model = &station.model;
    let mut seeds = vec![*near];
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for _ in 0..40 {
        let mut q = [0.0; 6];
        for (k, v) in q.iter_mut().enumerate() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let u = (x >> 11) as f64 / (1u64 << 53) as f64;
            *v = model.joints[k].lower + (model.joints[k].upper - model.joints[k].lower) * u;
        }
        seeds.push(q);
    }
    let options =
        IkOptions { position_tolerance: 5e-4, rotation_tolerance: 5e-3, max_iterations: 150, ..IkOptions::default() };
    model.inverse_kinematics(&local, &seeds, &options).map(|s| s.q)
}

/// Tilts about the travel axis tried for an approach, smallest first: top-down, then
/// leaning towards a side grasp.
pub const TILTS: [f64; 13] = [0.0, 0.25, -0.25, 0.5, -0.5, 0.75, -0.75, 1.0, -1.0, 1.25, -1.25, 1.5, -1.5];
/// Tilts across it.
const CROSS_TILTS: [f64; 5] = [0.0, 0.3, -0.3, 0.6, -0.6];
/// Near-vertical tilts for inserting a long object into a narrow container.
pub const INSERT_TILTS: [f64; 6] = [1.35, -1.35, 1.5, -1.5, 1.2, -1.2];

/// Solves a chain of tool poses built for one tilt (`poses(tilt)`), with the smallest tilt that works.
pub fn solve_chain(
    twin: &Twin,
    arm: Arm,
    tilts: &[f64],
    poses: &dyn Fn((f64, f64)) -> Vec<Isometry3<f64>>,
    near: &[f64; 6],
) -> Option<Vec<[f64; 6]>> {
    let combos = CROSS_TILTS.iter().flat_map(|c| tilts.iter().map(move |t| (*t, *c)));
    for tilt in combos {
        let mut out = Vec::new();
        let mut prev = *near;
        for pose in poses(tilt) {
            match try_solve(twin, arm, &pose, &prev) {
                Some(q) => {
                    prev = q;
                    out.push(q);
                }
                None => break,
            }
        }
        if out.len() == poses(tilt).len() {
            return Some(out);
        }
    }
    None
}

/// Joint waypoints along the straight line (and slerp) from tool pose `from` to `to`
/// (world), each solved from the previous, so the tool does not sweep sideways.
pub fn cartesian_path(
    twin: &Twin,
    arm: Arm,
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    q_from: &[f64; 6],
) -> Option<Vec<[f64; 6]>> {
    let distance = (to.translation.vector - from.translation.vector).norm();
    let angle = from.rotation.angle_to(&to.rotation);
    let n = ((distance / 0.01).max(angle / 0.05).ceil() as usize).max(1);
    let station = twin.station();
    let options =
        IkOptions { position_tolerance: 5e-4, rotation_tolerance: 5e-3, max_iterations: 100, ..IkOptions::default() };
    let mut q = *q_from;
    let mut out = Vec::with_capacity(n);
    for k in 1..=n {
        let pose = from.lerp_slerp(to, k as f64 / n as f64);
        let local = station.mount(arm).inverse() * pose;
        let sol = station.model.inverse_kinematics(&local, &[q], &options)?;
        // A jump means IK flipped to another branch: not a straight path.
        if sol.q.iter().zip(&q).any(|(a, b)| (a - b).abs() > 0.5) {
            return None;
        }
        q = sol.q;
        out.push(q);
    }
    Some(out)
}

/// Moves through joint waypoints of `arm` in `seconds`, gripper at `gripper`.
fn follow(twin: &mut Twin, target: &mut JointVector, arm: Arm, path: &[[f64; 6]], gripper: f64, seconds: f64) {
    let each = seconds / path.len().max(1) as f64;
    for q in path {
        let next = with_arm(*target, arm, q, gripper);
        let steps = (each / PHYSICS_DT_S).ceil().max(1.0) as usize;
        for k in 1..=steps {
            let v = target.lerp(&next, k as f64 / steps as f64);
            twin.write_command(&JointCommand::position(v)).unwrap();
            twin.step();
        }
        *target = next;
    }
}

fn go(twin: &mut Twin, target: &mut JointVector, arm: Arm, q: &[f64; 6], gripper: f64, seconds: f64) {
    let next = with_arm(*target, arm, q, gripper);
    move_to(twin, target, next, seconds);
}

fn with_arm(mut v: JointVector, arm: Arm, q: &[f64; 6], gripper: f64) -> JointVector {
    let o = arm.offset();
    v.0[o..o + 6].copy_from_slice(q);
    v[o + 6] = gripper;
    v
}

/// Where and how to grasp an object: tool point (world), finger travel direction, and the
/// tool point's height above the object's bottom.
pub fn grasp_of(twin: &Twin, index: usize) -> (Vector3<f64>, Vector3<f64>, f64) {
    let spec = &twin.scene().spec.objects[index];
    let pose = twin.object_pose(index);
    let x_dir = pose.rotation * Vector3::x();
    let y_dir = pose.rotation * Vector3::y();
    let h = spec.shape.height();
    // Keep the pads (2.5 cm below the tool point) off the table.
    let pad_clearance = 0.027;
    match spec.shape {
        ShapeSpec::Cup { radius, wall, .. } => {
            // Too wide to span: pinch the rim, fingers across the wall.
            let p = pose * nalgebra::Point3::new(radius - wall / 2.0, 0.0, h - 0.012);
            (p.coords, x_dir, h - 0.012)
        }
        _ => {
            let half = spec.shape.footprint_half();
            let travel = if half[0] <= half[1] { x_dir } else { y_dir };
            let z = (h / 2.0).max(pad_clearance).min(h.max(pad_clearance));
            // Tall objects: high enough for the pads, low enough for a side grasp.
            let z = if h > 0.14 {
                0.6 * h
            } else if h > 0.06 {
                h - 0.03
            } else {
                z
            };
            let p = pose * nalgebra::Point3::new(0.0, 0.0, z);
            (p.coords, travel, z)
        }
    }
}

/// Runs a scripted pick-and-place of `task`, placing at `place_offset` (world x, y)
/// from the goal's centre. Returns after the gripper has let go and retreated.
pub fn pick_and_place(twin: &mut Twin, task: &TaskSpec, place_offset: [f64; 2]) {
    let scene = twin.scene().clone();
    let si = scene.object_index(&task.source).unwrap();
    let ti = scene.object_index(&task.target).unwrap();
    let (grasp, travel, grasp_height) = grasp_of(twin, si);
    let mut target = twin.station().home;
    let near = [0.0, 1.5, -1.5, 0.0, 0.8, 0.0];
    let up = Vector3::new(0.0, 0.0, 1.0);
    // Back off along the approach for the pre-grasp; lift straight up.
    let approach_chain = |p: Vector3<f64>, back: f64, rise: f64| {
        move |tilt: (f64, f64)| {
            let at = top_down(p, travel, tilt);
            let approach = at.rotation * Vector3::z();
            vec![top_down(p - approach * back, travel, tilt), at, top_down(p + up * rise, travel, tilt)]
        }
    };

    let goal_pose = twin.object_pose(ti);
    let goal = &scene.spec.objects[ti];
    let top = goal_pose.translation.vector.z + goal.shape.height();
    // A long object going into a narrow container is turned upright (tilted about the
    // finger travel) and let go with its lower end just above the rim.
    let source = &scene.spec.objects[si];
    let long = source.shape.footprint_half()[0].max(source.shape.footprint_half()[1]);
    let opening = goal.shape.footprint_half()[0].min(goal.shape.footprint_half()[1]);
    let upright = task.relation == Relation::Inside && 2.0 * long > 1.6 * opening;
    let release_z = match task.relation {
        Relation::Inside if upright => top + 0.01 + long,
        Relation::Inside => top + 0.015 + grasp_height,
        Relation::OnTopOf => top + 0.006 + grasp_height,
    };
    let drop = Vector3::new(
        goal_pose.translation.vector.x + place_offset[0],
        goal_pose.translation.vector.y + place_offset[1],
        release_z,
    );

    // The arm on the object's side first, the other if it cannot do every waypoint.
    let first = arm_for(grasp.y);
    let other = first.other();
    let plan = [first, other].into_iter().find_map(|arm| {
        let pick = solve_chain(twin, arm, &TILTS, &approach_chain(grasp, 0.1, 0.14), &near)?;
        let place_poses = |tilt: (f64, f64)| {
            let at = top_down(drop, travel, tilt);
            vec![top_down(drop + up * 0.08, travel, tilt), at, top_down(drop + up * 0.1, travel, tilt)]
        };
        let place_tilts: &[f64] = if upright { &INSERT_TILTS } else { &TILTS };
        let place = solve_chain(twin, arm, place_tilts, &place_poses, &pick[2])?;
        // Straight tool paths between the key poses; fall back to the joint-space move.
        let fk = |q: &[f64; 6]| twin.station().mount(arm) * twin.station().model.forward_kinematics(q, 0.0).tcp;
        let path =
            |a: &[f64; 6], b: &[f64; 6]| cartesian_path(twin, arm, &fk(a), &fk(b), a).unwrap_or_else(|| vec![*b]);
        let segments = vec![
            path(&pick[0], &pick[1]),
            path(&pick[1], &pick[2]),
            path(&pick[2], &place[0]),
            path(&place[0], &place[1]),
            path(&place[1], &place[2]),
        ];
        Some((arm, pick, place, segments))
    });
    let Some((arm, pick, _place, segments)) = plan else {
        panic!("{}: no arm reaches every waypoint (grasp {:?}, drop {:?})", task.id, grasp.as_slice(), drop.as_slice());
    };
    let (q_pre, q_grasp) = (pick[0], pick[1]);

    go(twin, &mut target, arm, &q_pre, 1.0, 1.2);
    settle(twin, target, 2.0);
    follow(twin, &mut target, arm, &segments[0], 1.0, 0.8);
    settle(twin, target, 2.0);
    let closed = with_arm(target, arm, &q_grasp, 0.0);
    hold(twin, closed, 0.6);
    target = closed;
    follow(twin, &mut target, arm, &segments[1], 0.0, 0.8);
    follow(twin, &mut target, arm, &segments[2], 0.0, 1.5);
    follow(twin, &mut target, arm, &segments[3], 0.0, 0.6);
    settle(twin, target, 2.0);
    let q_place = *segments[3].last().unwrap_or(&q_grasp);
    let open = with_arm(target, arm, &q_place, 1.0);
    hold(twin, open, 0.5);
    target = open;
    follow(twin, &mut target, arm, &segments[4], 1.0, 0.6);
    // Let the object come to rest before the predicate is judged.
    hold(twin, target, 2.0);
}
