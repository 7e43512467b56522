//! Safety limiter: every command leaves the loop inside position, velocity and acceleration limits.
//!
//! Velocity and acceleration are checked as libfranka checks them: by finite
//! differences of consecutive commanded positions at the tick period. The
//! position limit is enforced with braking distance, so a joint moving towards a
//! limit is decelerated in time and never has to stop faster than allowed.
//!
//! A target the joint cannot follow (a step, or a target moving faster than the
//! limits) is chased without overshoot: the joint moves with the target's own
//! velocity plus the largest speed at which the remaining error can still be
//! braked away. A plain clamp of `(target - q) / dt` would instead overshoot and
//! ring around a static target forever (bang-bang without braking).

use serde::{Deserialize, Serialize};

use crate::command::JointCommand;
use crate::joint::{DOF, JointMask, JointVector};
use crate::limits::{JointLimit, JointLimits};

/// What the limiter changed in one command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Interventions {
    /// The command held NaN or infinity and was replaced by the last safe target.
    pub non_finite: bool,
    /// The gains were negative or not finite and were dropped.
    pub bad_gains: bool,
    /// Joints whose target was clamped into the position range (or braked before it).
    pub position: JointMask,
    /// Joints whose finite-difference velocity was clamped.
    pub velocity: JointMask,
    /// Joints whose finite-difference acceleration was clamped.
    pub acceleration: JointMask,
    /// Joints whose jerk was clamped.
    pub jerk: JointMask,
}

impl Interventions {
    /// True when the command passed unchanged.
    pub fn is_empty(&self) -> bool {
        !self.non_finite
            && !self.bad_gains
            && self.position.is_empty()
            && self.velocity.is_empty()
            && self.acceleration.is_empty()
            && self.jerk.is_empty()
    }
}

/// Ticks on which each kind of intervention happened, since the limiter was built.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct InterventionCounts {
    /// Commands rejected for NaN / infinity.
    pub non_finite: u64,
    /// Commands whose gains were dropped.
    pub bad_gains: u64,
    /// Ticks with a position clamp.
    pub position: u64,
    /// Ticks with a velocity clamp.
    pub velocity: u64,
    /// Ticks with an acceleration clamp.
    pub acceleration: u64,
    /// Ticks with a jerk clamp.
    pub jerk: u64,
}

/// The safety limiter. Holds the last two commanded positions (as position and
/// finite-difference velocity) and the last acceleration.
#[derive(Clone, Debug)]
pub struct Limiter {
    limits: JointLimits,
    dt_s: f64,
    position: JointVector,
    velocity: JointVector,
    acceleration: JointVector,
    last_safe_target: JointVector,
    last_target: JointVector,
    counts: InterventionCounts,
}

/// Largest speed towards a limit `distance` away such that full braking at
/// `accel` (discrete steps of `dt`) stops before reaching it.
fn braking_speed(distance: f64, accel: f64, dt: f64) -> f64 {
    if distance <= 0.0 {
        return 0.0;
    }
    let a_dt = accel * dt;
    -a_dt + libm::sqrt(a_dt * a_dt + 2.0 * accel * distance)
}

impl Limiter {
    /// A limiter for a loop of period `dt_s` (s, > 0), starting from the measured
    /// `position` and `velocity` (the velocity is clamped to the limits).
    pub fn new(limits: JointLimits, dt_s: f64, position: JointVector, velocity: JointVector) -> Self {
        let mut l = Limiter {
            limits,
            dt_s,
            position,
            velocity,
            acceleration: JointVector::ZERO,
            last_safe_target: position,
            last_target: position,
            counts: InterventionCounts::default(),
        };
        l.reset(position, velocity);
        l
    }

    /// Restarts from a measured state (after a fault, or when the drives were re-enabled).
    pub fn reset(&mut self, position: JointVector, velocity: JointVector) {
        self.position = position;
        for i in 0..DOF {
            let v = if velocity[i].is_finite() { velocity[i] } else { 0.0 };
            let vmax = self.limits.joint(i).velocity;
            self.velocity[i] = v.clamp(-vmax, vmax);
        }
        self.acceleration = JointVector::ZERO;
        self.last_safe_target = position;
        self.last_target = position;
    }

    /// The limits in force.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// Last commanded position (rad; grippers normalized).
    pub fn position(&self) -> &JointVector {
        &self.position
    }

    /// Finite-difference velocity of the last command (rad/s; grippers 1/s).
    pub fn velocity(&self) -> &JointVector {
        &self.velocity
    }

    /// Last target that passed the finiteness check (after position clamping).
    pub fn last_safe_target(&self) -> &JointVector {
        &self.last_safe_target
    }

    /// Interventions counted so far.
    pub fn counts(&self) -> &InterventionCounts {
        &self.counts
    }

    /// Limits `desired` into a safe command for this tick.
    pub fn limit(&mut self, desired: &JointCommand) -> (JointCommand, Interventions) {
        let mut iv = Interventions::default();
        let finite = desired.position.is_finite() && desired.velocity.is_none_or(|v| v.is_finite());
        let target = if finite {
            desired.position
        } else {
            iv.non_finite = true;
            self.last_safe_target
        };
        let gains = match desired.gains {
            Some(g) if !g.is_valid() => {
                iv.bad_gains = true;
                None
            }
            other => other,
        };
        let mut clamped_target = target;
        for (i, t) in clamped_target.0.iter_mut().enumerate() {
            let lim = self.limits.joint(i);
            let c = t.clamp(lim.min, lim.max);
            if c != *t {
                iv.position.insert(i);
            }
            *t = c;
        }
        if finite {
            self.last_safe_target = clamped_target;
        }
        for i in 0..DOF {
            self.step_joint(i, clamped_target[i], &mut iv);
        }
        self.count(&iv);
        let command = JointCommand { position: self.position, velocity: Some(self.velocity), gains };
        (command, iv)
    }

    /// A braking command: every joint decelerates as fast as allowed towards zero
    /// velocity without reversing, then stays. Used for controlled stops.
    pub fn brake(&mut self) -> (JointCommand, Interventions) {
        let mut iv = Interventions::default();
        let here = self.position;
        self.last_target = here;
        for i in 0..DOF {
            self.step_joint(i, here[i], &mut iv);
        }
        // Where the arm comes to rest is now the safe target: a later watchdog hold
        // must keep it there, not drive back to a target from before the stop.
        self.last_safe_target = self.position;
        // Braking is asked for, not a correction of a bad command: only report hard clamps.
        iv.velocity = JointMask::NONE;
        iv.acceleration = JointMask::NONE;
        self.count(&iv);
        (JointCommand { position: self.position, velocity: Some(self.velocity), gains: None }, iv)
    }

    fn count(&mut self, iv: &Interventions) {
        let c = &mut self.counts;
        c.non_finite += iv.non_finite as u64;
        c.bad_gains += iv.bad_gains as u64;
        c.position += !iv.position.is_empty() as u64;
        c.velocity += !iv.velocity.is_empty() as u64;
        c.acceleration += !iv.acceleration.is_empty() as u64;
        c.jerk += !iv.jerk.is_empty() as u64;
    }

    fn step_joint(&mut self, i: usize, target: f64, iv: &mut Interventions) {
        let lim: JointLimit = *self.limits.joint(i);
        let dt = self.dt_s;
        let q0 = self.position[i];
        let v0 = self.velocity[i];
        let a_dt = lim.acceleration * dt;

        // Hard limits on this tick's velocity: the speed limit, the acceleration
        // limit, and braking distance to both ends of the range.
        let acc_lo = f64::max(-lim.velocity, v0 - a_dt);
        let acc_hi = f64::min(lim.velocity, v0 + a_dt);
        let brake_hi = braking_speed(lim.max - q0, lim.acceleration, dt);
        let brake_lo = -braking_speed(q0 - lim.min, lim.acceleration, dt);
        let (mut lo, mut hi) = (f64::max(acc_lo, brake_lo), f64::min(acc_hi, brake_hi));
        if lo > hi {
            // Only reachable from a state that was already unsafe (e.g. started
            // outside the range): the acceleration limit wins; brake as hard as allowed.
            let v = if acc_lo > brake_hi { acc_lo } else { acc_hi };
            lo = v;
            hi = v;
        }

        // Follow the target's velocity, and close the error left from earlier ticks
        // no faster than it can be braked away (no overshoot, no ringing).
        let target_velocity = (target - self.last_target[i]) / dt;
        let error = self.last_target[i] - q0;
        let chase = if error >= 0.0 {
            braking_speed(error, lim.acceleration, dt)
        } else {
            -braking_speed(-error, lim.acceleration, dt)
        };
        self.last_target[i] = target;
        let wanted = target_velocity + chase;
        let mut v = wanted.clamp(lo, hi);
        if v != wanted || libm::fabs(chase * dt - error) > 1e-12 {
            if wanted > lim.velocity || wanted < -lim.velocity {
                iv.velocity.insert(i);
            }
            if wanted > v0 + a_dt || wanted < v0 - a_dt || libm::fabs(chase * dt - error) > 1e-12 {
                iv.acceleration.insert(i);
            }
            if (wanted > brake_hi && v == brake_hi) || (wanted < brake_lo && v == brake_lo) {
                iv.position.insert(i);
            }
        }

        if let Some(jerk) = lim.jerk {
            // Soft: applied only where it leaves the hard interval non-empty.
            let a0 = self.acceleration[i];
            let j_lo = f64::max(lo, v0 + (a0 - jerk * dt) * dt);
            let j_hi = f64::min(hi, v0 + (a0 + jerk * dt) * dt);
            if j_lo <= j_hi {
                let vj = v.clamp(j_lo, j_hi);
                if vj != v {
                    iv.jerk.insert(i);
                    v = vj;
                }
            }
        }

        let q = (q0 + v * dt).clamp(f64::min(lim.min, q0), f64::max(lim.max, q0));
        let v_actual = (q - q0) / dt;
        self.acceleration[i] = (v_actual - v0) / dt;
        self.velocity[i] = v_actual;
        self.position[i] = q;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limiter() -> Limiter {
        let home = JointVector::from_arms([0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5], [0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5]);
        Limiter::new(JointLimits::default(), 0.002, home, JointVector::ZERO)
    }

    #[test]
    fn nan_holds_the_last_safe_target() {
        let mut l = limiter();
        let good = JointCommand::position(*l.position());
        l.limit(&good);
        let mut bad = good;
        bad.position[4] = f64::NAN;
        let (out, iv) = l.limit(&bad);
        assert!(iv.non_finite);
        assert!(out.position.is_finite());
        assert_eq!(out.position, good.position);
        assert_eq!(l.counts().non_finite, 1);
    }

    #[test]
    fn a_far_target_is_approached_within_rate_limits() {
        let mut l = limiter();
        let mut far = *l.position();
        far[0] = 2.0;
        let (out, iv) = l.limit(&JointCommand::position(far));
        let a_max = JointLimits::default().joint(0).acceleration;
        // First tick from rest: the acceleration limit allows a * dt^2 of travel.
        assert!((out.position[0] - a_max * 0.002 * 0.002).abs() < 1e-12);
        assert!(iv.acceleration.contains(0));
        assert!(iv.velocity.contains(0));
    }

    #[test]
    fn targets_beyond_the_range_are_clamped_and_braked_before_it() {
        let mut l = limiter();
        let mut beyond = *l.position();
        beyond[2] = 1.0; // elbow max is 0.0
        let mut peak: f64 = -10.0;
        for _ in 0..2000 {
            let (out, _) = l.limit(&JointCommand::position(beyond));
            peak = peak.max(out.position[2]);
        }
        assert!(peak <= 0.0, "elbow went past its max: {peak}");
        assert!((l.position()[2] - 0.0).abs() < 1e-9, "settles at the limit");
        assert!(l.counts().position > 0);
    }

    #[test]
    fn a_step_target_is_reached_without_overshoot_or_ringing() {
        let mut l = limiter();
        let mut step = *l.position();
        step[0] = 1.0;
        step[9] = -1.8;
        let mut peak: f64 = 0.0;
        for _ in 0..1000 {
            let (out, _) = l.limit(&JointCommand::position(step));
            peak = peak.max(out.position[0]);
            assert!(out.position[9] >= -1.8 - 1e-12);
        }
        assert!(peak <= 1.0 + 1e-12, "overshoot to {peak}");
        assert_eq!(l.position()[0], 1.0);
        assert_eq!(l.position()[9], -1.8);
        assert_eq!(l.velocity()[0], 0.0);
    }

    #[test]
    fn brake_stops_without_reversing() {
        let mut l = limiter();
        let mut far = *l.position();
        far[0] = 2.0;
        for _ in 0..200 {
            l.limit(&JointCommand::position(far));
        }
        let moving = l.velocity()[0];
        assert!(moving > 1.0);
        let mut last = l.position()[0];
        for _ in 0..500 {
            let (out, _) = l.brake();
            assert!(out.position[0] >= last, "no reversal");
            last = out.position[0];
        }
        assert_eq!(l.velocity()[0], 0.0);
        assert_eq!(l.last_safe_target(), l.position(), "a later hold keeps the rest position");
    }

    #[test]
    fn invalid_gains_are_dropped() {
        let mut l = limiter();
        let mut cmd = JointCommand::position(*l.position());
        cmd.gains = Some(crate::command::Gains { kp: JointVector::splat(-1.0), kd: JointVector::ZERO });
        let (out, iv) = l.limit(&cmd);
        assert!(iv.bad_gains);
        assert!(out.gains.is_none());
    }
}
