//! Inverse kinematics of an [`ArmModel`]: damped least squares on the geometric Jacobian,
//! inside the joint limits, from several seeds.

use nalgebra::{Isometry3, Matrix6, Vector3, Vector6};

use super::ArmModel;

/// Settings of the solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkOptions {
    /// Iterations per seed.
    pub max_iterations: usize,
    /// Position tolerance, m.
    pub position_tolerance: f64,
    /// Orientation tolerance, rad.
    pub rotation_tolerance: f64,
    /// Damping of the least squares (larger is steadier near singularities).
    pub damping: f64,
    /// Largest joint change per iteration, rad.
    pub max_step: f64,
    /// A seed is given up when its error (m + rad) has not fallen by 1 % over this many
    /// iterations (stuck at a joint limit or a local minimum: a pose out of reach spent
    /// every iteration of every seed); 0 never gives up early.
    pub stall_iterations: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            max_iterations: 300,
            position_tolerance: 1e-4,
            rotation_tolerance: 1e-3,
            damping: 0.02,
            max_step: 0.2,
            stall_iterations: 10,
        }
    }
}

/// A solution of the tool pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkSolution {
    /// Joint angles, rad.
    pub q: [f64; 6],
    /// Remaining position error, m.
    pub position_error: f64,
    /// Remaining orientation error, rad.
    pub rotation_error: f64,
}

/// Longest stall window [`IkOptions::stall_iterations`] takes (longer ones are cut to it).
pub const MAX_STALL_ITERATIONS: usize = 64;

impl ArmModel {
    /// Geometric Jacobian of the tool point at `q`: rows linear (m/rad) then angular (rad/rad), base frame.
    pub fn tool_jacobian(&self, q: &[f64; 6]) -> Matrix6<f64> {
        let pose = self.forward_kinematics(q, 0.0);
        let tool = pose.tcp.translation.vector;
        let mut j = Matrix6::zeros();
        for k in 0..6 {
            let frame = pose.links[k] * self.joints[k].origin;
            let axis = frame.rotation * self.joints[k].axis.into_inner();
            let lin = axis.cross(&(tool - frame.translation.vector));
            j.fixed_view_mut::<3, 1>(0, k).copy_from(&lin);
            j.fixed_view_mut::<3, 1>(3, k).copy_from(&axis);
        }
        j
    }

    fn pose_error(&self, q: &[f64; 6], target: &Isometry3<f64>) -> (Vector6<f64>, f64, f64) {
        let tcp = self.forward_kinematics(q, 0.0).tcp;
        let dp = target.translation.vector - tcp.translation.vector;
        let dr: Vector3<f64> = (target.rotation * tcp.rotation.inverse()).scaled_axis();
        let mut e = Vector6::zeros();
        e.fixed_rows_mut::<3>(0).copy_from(&dp);
        e.fixed_rows_mut::<3>(3).copy_from(&dr);
        (e, dp.norm(), dr.norm())
    }

    /// Joint angles putting the tool point at `target` (base frame), tried from each
    /// seed in order; the first converged solution, else `None`. A pose beyond the
    /// wrist's reach ([`ArmModel::certainly_out_of_reach`]) is `None` without iterating.
    pub fn inverse_kinematics(
        &self,
        target: &Isometry3<f64>,
        seeds: &[[f64; 6]],
        options: &IkOptions,
    ) -> Option<IkSolution> {
        if self.certainly_out_of_reach(target, options.position_tolerance, options.rotation_tolerance) {
            return None;
        }
        let mut best: Option<IkSolution> = None;
        for seed in seeds {
            let mut q = *seed;
            self.clamp(&mut q);
            // The error of the last `stall_iterations` iterations, a ring.
            let mut recent = [f64::INFINITY; MAX_STALL_ITERATIONS];
            let window = options.stall_iterations.min(MAX_STALL_ITERATIONS);
            for iteration in 0..options.max_iterations {
                let (e, ep, er) = self.pose_error(&q, target);
                if ep <= options.position_tolerance && er <= options.rotation_tolerance {
                    return Some(IkSolution { q, position_error: ep, rotation_error: er });
                }
                if window > 0 {
                    let slot = &mut recent[iteration % window];
                    let stalled = iteration >= window && ep + er > 0.99 * *slot;
                    *slot = ep + er;
                    if stalled {
                        break;
                    }
                }
                let j = self.tool_jacobian(&q);
                let jjt = j * j.transpose() + Matrix6::identity() * options.damping * options.damping;
                let Some(step) = jjt.lu().solve(&e).map(|x| j.transpose() * x) else { break };
                let scale = (options.max_step / step.amax().max(1e-12)).min(1.0);
                for k in 0..6 {
                    q[k] += step[k] * scale;
                }
                self.clamp(&mut q);
            }
            let (_, ep, er) = self.pose_error(&q, target);
            if best.is_none_or(|b| ep + er < b.position_error + b.rotation_error) {
                best = Some(IkSolution { q, position_error: ep, rotation_error: er });
            }
        }
        best.filter(|b| {
            b.position_error <= options.position_tolerance && b.rotation_error <= options.rotation_tolerance
        })
    }

    fn clamp(&self, q: &mut [f64; 6]) {
        for (v, j) in q.iter_mut().zip(&self.joints) {
            *v = v.clamp(j.lower, j.upper);
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::model::ArmKind;

    use super::*;

    #[test]
    fn ik_recovers_reachable_poses_of_both_arms() {
        for (kind, q_true, seed) in [
            (ArmKind::Piper, [0.3, 1.2, -1.1, 0.2, 0.4, -0.3], [0.0, 1.0, -1.0, 0.0, 0.0, 0.0]),
            (ArmKind::Vx300s, [0.2, -0.5, 0.6, 0.1, 0.5, 0.2], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ] {
            let m = kind.load().unwrap();
            let target = m.forward_kinematics(&q_true, 0.0).tcp;
            let sol = m.inverse_kinematics(&target, &[seed], &IkOptions::default()).expect("solves");
            let reached = m.forward_kinematics(&sol.q, 0.0).tcp;
            assert!((reached.translation.vector - target.translation.vector).norm() < 1e-4, "{kind:?}");
        }
    }

    #[test]
    fn giving_up_stalled_seeds_finds_the_same_poses() {
        // Tool poses over the Piper's joint ranges, half of them turned 0.6 rad off what
        // the joints gave (many of those out of reach within the wrist's limits), solved
        // from the spread seeds motion uses, with and without the stall rule.
        let m = ArmKind::Piper.load().unwrap();
        let ranges = m.joint_ranges();
        let spread = |k: usize, alpha: [f64; 6]| -> [f64; 6] {
            std::array::from_fn(|j| ranges[j].0 + (0.5 + alpha[j] * k as f64).fract() * (ranges[j].1 - ranges[j].0))
        };
        let seeds: Vec<[f64; 6]> =
            (1..=24).map(|k| spread(k, [0.618_034, 0.754_878, 0.569_840, 0.682_328, 0.724_492, 0.535_687])).collect();
        let quick =
            IkOptions { position_tolerance: 5e-4, rotation_tolerance: 5e-3, max_iterations: 150, ..Default::default() };
        let never = IkOptions { stall_iterations: 0, ..quick };
        let (mut solved, mut differ) = (0, 0);
        for k in 0..200 {
            let q = spread(k + 100, [0.414_214, 0.732_051, 0.236_068, 0.645_751, 0.316_625, 0.872_983]);
            let mut target = m.forward_kinematics(&q, 0.0).tcp;
            if k % 2 == 1 {
                target.rotation *= nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::y_axis(), 0.6);
            }
            let a = m.inverse_kinematics(&target, &seeds, &quick);
            let b = m.inverse_kinematics(&target, &seeds, &never);
            solved += usize::from(b.is_some());
            differ += usize::from(a.is_some() != b.is_some());
        }
        assert!(solved > 100 && solved < 200, "a mix of reachable and unreachable poses: {solved}");
        assert!(differ <= 2, "{differ} of 200 poses solved by one and not the other");
    }

    #[test]
    fn the_jacobian_matches_finite_differences() {
        let m = ArmKind::Piper.load().unwrap();
        let q = [0.2, 1.0, -0.8, 0.3, 0.2, 0.1];
        let j = m.tool_jacobian(&q);
        for k in 0..6 {
            let mut q2 = q;
            q2[k] += 1e-6;
            let d = (m.forward_kinematics(&q2, 0.0).tcp.translation.vector
                - m.forward_kinematics(&q, 0.0).tcp.translation.vector)
                / 1e-6;
            assert!((d - j.fixed_view::<3, 1>(0, k)).norm() < 1e-5, "column {k}");
        }
    }
}
