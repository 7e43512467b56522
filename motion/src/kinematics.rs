//! Kinematics for planning: the twin's arm models (`sim_twin::model`: FK and damped
//! least squares IK within the joint limits) with the tolerances and seeds the
//! trajectory agent needs: a tool pose solved to 1e-7 m and 1e-6 rad, from the caller's
//! seed first, then from seeds spread over the joint ranges.

use nalgebra::Isometry3;
use sim_twin::model::{ArmModel, IkOptions, IkSolution};

/// Tight solver settings (planning needs poses that FK reproduces to a micrometre): a
/// nearly undamped Gauss-Newton polish from a solution the damped solver found.
pub fn precise() -> IkOptions {
    IkOptions {
        max_iterations: 100,
        position_tolerance: 1e-7,
        rotation_tolerance: 1e-6,
        damping: 1e-6,
        max_step: 0.05,
        ..IkOptions::default()
    }
}

/// Seeds: `near` first, then 47 points of a fixed low-discrepancy spread over the joint
/// ranges (the same every call, so results are deterministic).
pub fn seeds(model: &ArmModel, near: &[f64; 6]) -> Vec<[f64; 6]> {
    let ranges = model.joint_ranges();
    let mut out = vec![*near];
    for k in 0..47 {
        // A low-discrepancy spread: the k-th point of an additive recurrence per joint.
        let s: [f64; 6] = std::array::from_fn(|j| {
            let alpha = [0.618_034, 0.754_878, 0.569_840, 0.682_328, 0.724_492, 0.535_687][j];
            let u = (0.5 + alpha * (k + 1) as f64).fract();
            ranges[j].0 + u * (ranges[j].1 - ranges[j].0)
        });
        out.push(s);
    }
    out
}

/// Joint angles putting the tool at `target` (arm base frame), or `None` when no seed
/// converges (unreachable, or only outside the limits).
pub fn solve(model: &ArmModel, target: &Isometry3<f64>, near: &[f64; 6]) -> Option<IkSolution> {
    // Damped first (robust far from the solution, near singularities), then polished.
    let rough = IkOptions { max_iterations: 400, ..IkOptions::default() };
    seeds(model, near).iter().find_map(|seed| {
        let coarse = model.inverse_kinematics(target, std::slice::from_ref(seed), &rough)?;
        model.inverse_kinematics(target, &[coarse.q], &precise())
    })
}

/// Execution-grade settings: 0.5 mm and 5 mrad, what the servo tracking resolves.
pub fn quick() -> IkOptions {
    IkOptions { position_tolerance: 5e-4, rotation_tolerance: 5e-3, max_iterations: 150, ..IkOptions::default() }
}

/// Joint angles near `near` putting the tool at `target` (arm base frame) to
/// [`quick`] tolerances: `near` first, then the first 23 spread seeds. For screening
/// many candidates, where most of the time goes into the ones that fail.
pub fn solve_quick(model: &ArmModel, target: &Isometry3<f64>, near: &[f64; 6]) -> Option<[f64; 6]> {
    let seeds = seeds(model, near);
    model.inverse_kinematics(target, &seeds[..24], &quick()).map(|s| s.q)
}

/// Joint angles continuing from `from` (one seed, no branch change): for dense paths,
/// where each pose is a small step from the last. `None` when the solution would jump
/// more than `max_jump` rad in some joint (a branch flip, not a continuous path).
pub fn solve_continuing(model: &ArmModel, target: &Isometry3<f64>, from: &[f64; 6], max_jump: f64) -> Option<[f64; 6]> {
    let options = IkOptions { max_iterations: 100, ..quick() };
    let s = model.inverse_kinematics(target, std::slice::from_ref(from), &options)?;
    s.q.iter().zip(from).all(|(a, b)| (a - b).abs() <= max_jump).then_some(s.q)
}
