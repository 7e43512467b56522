//! DART-style perturbed demonstrations (Laskey et al. 2017, "DART: Noise Injection for
//! Robust Imitation Learning"): the arm executes the program's reach with a smooth joint
//! detour added, while the recorded action stays the program's clean target.
//!
//! Why: a policy cloned from clean demonstrations only ever saw states on the
//! demonstrated paths. In closed loop its own small errors take the arm off them, and
//! from there, with absolute joint targets, it follows its arm rather than the object
//! (measured on S3-1: the hand's x follows the bottle's reset with slope 0.23-0.56 in
//! closed loop against 0.85-1.0 teacher-forced). A perturbed demonstration shows states
//! off the path with labels that lead back to it, and the way back depends on where the
//! object is, which only the cameras tell.
//!
//! The detour covers the reach: the transit from home to the pre-grasp and the straight
//! approach to the grasp, and it fades to nothing at the grasp, so the contact, the lift
//! and everything after run as planned and the demonstration is validated by the same
//! execution checks as any other. An attempt whose detour moved any object more than
//! [`crate::execute::MAX_DETOUR_DISTURBANCE_M`] by the grasp is rejected (a clean
//! approach already nudges S3-1's bottle by 4-6 mm). What it does to the built-in
//! policy is in docs/results/learner.md.
//! The other arm and both grippers are never perturbed.

use control::JointVector;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

use crate::sequencer::{Segment, TimedProgram};

/// Fraction of the reach before the detour starts: the arm first accelerates from rest
/// on the clean targets (where the loop's limiter clips a detour, the command less the
/// offset is no longer the clean label).
const DELAY: f64 = 0.2;
/// Fraction of the reach over which the detour then rises (raised cosine).
const RISE: f64 = 0.25;
/// Fraction of the reach, at its end, over which it falls back to nothing at the grasp.
const FALL: f64 = 0.35;

/// A reach perturbation: per attempt, one Gaussian offset per arm joint, scaled by a
/// smooth envelope over the reach (home to pre-grasp to grasp).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReachPerturbation {
    /// Standard deviation of each of the moving arm's six joint offsets at the
    /// envelope's peak, rad.
    pub sigma_rad: f64,
}

impl ReachPerturbation {
    /// Offsets to add to `program`'s sent targets, one per step (zero outside the
    /// reach), drawn from `seed`. Empty when the program has no transit and approach
    /// or the spread is zero.
    pub fn offsets(&self, program: &TimedProgram, seed: u64) -> Vec<JointVector> {
        let (Some(to_pre), Some(approach)) = (program.segment(Segment::ToPreGrasp), program.segment(Segment::Approach))
        else {
            return Vec::new();
        };
        let (start, end) = (to_pre.steps.0, approach.steps.1);
        if self.sigma_rad <= 0.0 || end <= start {
            return Vec::new();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xDA27_0FF5_E75E_ED00);
        let mut detour = [0.0; 6];
        for d in &mut detour {
            *d = self.sigma_rad * standard_normal(&mut rng);
        }
        let o = program.arm.offset();
        let mut out = vec![JointVector::ZERO; program.steps.len()];
        for (s, v) in out.iter_mut().enumerate().take(end + 1).skip(start) {
            let u = (s - start) as f64 / (end - start) as f64;
            let e = envelope(u);
            for (j, d) in detour.iter().enumerate() {
                v[o + j] = e * d;
            }
        }
        out
    }
}

/// 0 at the reach's start (until [`DELAY`]) and end, 1 in between, raised-cosine ramps (`u` in [0, 1]).
fn envelope(u: f64) -> f64 {
    let ramp = |x: f64| 0.5 - 0.5 * (std::f64::consts::PI * x.clamp(0.0, 1.0)).cos();
    ramp((u - DELAY) / RISE) * ramp((1.0 - u) / FALL)
}

/// One standard normal draw (Box-Muller).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let unit = |rng: &mut ChaCha8Rng| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    let u1 = unit(rng).max(f64::MIN_POSITIVE);
    let u2 = unit(rng);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_envelope_is_zero_at_both_ends_and_one_mid_reach() {
        assert_eq!(envelope(0.0), 0.0);
        assert_eq!(envelope(DELAY), 0.0);
        assert!(envelope(1.0).abs() < 1e-12);
        assert_eq!(envelope(0.5), 1.0);
        assert!(envelope(DELAY + 0.1) > 0.0 && envelope(DELAY + 0.1) < 1.0);
        assert!(envelope(0.9) > 0.0 && envelope(0.9) < 1.0);
    }

    #[test]
    fn normals_have_unit_spread() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let draws: Vec<f64> = (0..20_000).map(|_| standard_normal(&mut rng)).collect();
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        let sd = (draws.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / draws.len() as f64).sqrt();
        assert!(mean.abs() < 0.03 && (sd - 1.0).abs() < 0.03, "mean {mean}, sd {sd}");
    }
}
