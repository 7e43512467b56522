//! ACT's temporal ensembling (Zhao et al. 2023, sec. 3.3) on the client side of the
//! policy: the policy is asked every few steps, and each step's target is the weighted
//! mean of every prediction made for it by the chunks still covering it, the oldest
//! weighted most (`w = exp(-m i)`, `i` counting the later requests' steps since the
//! oldest), so that a new request bends the motion instead of switching it.
//!
//! It lives outside the control loop, beside the policy client: the loop still
//! executes plain chunks (the ensembled one replaces the last, cross-faded as any new
//! chunk is), so the real-time path is unchanged.

use std::collections::VecDeque;

use anyhow::{Result, bail};
use control::DOF;
use policy_bridge::protocol::ActionReply;

/// ACT's weight decay per policy step (its paper's `m`).
pub const ACT_DECAY_PER_STEP: f64 = 0.01;

/// Chunks kept at most (a request every step of a 64-step chunk).
const MAX_KEPT: usize = control::MAX_CHUNK_LEN;

/// The replies of one episode so far, and how they are combined. Make one per episode.
pub struct TemporalEnsemble {
    decay_per_step: f64,
    /// Earlier replies still covering a step to come, oldest first.
    kept: VecDeque<ActionReply>,
}

impl TemporalEnsemble {
    /// An ensemble with weight decay `decay_per_step` (`m`, per 50 Hz step; 0: a plain
    /// mean; ACT uses [`ACT_DECAY_PER_STEP`]). A negative or non-finite decay is an
    /// error.
    pub fn new(decay_per_step: f64) -> Result<Self> {
        if !(decay_per_step.is_finite() && decay_per_step >= 0.0) {
            bail!("temporal ensemble decay {decay_per_step} is invalid, expected a finite value >= 0 per step");
        }
        Ok(TemporalEnsemble { decay_per_step, kept: VecDeque::new() })
    }

    /// Forgets the earlier predictions (after a correction, whose motion they did not
    /// foresee).
    pub fn clear(&mut self) {
        self.kept.clear();
    }

    /// The chunk to execute now that `reply` came: as long as `reply`, from its start
    /// step, each step the weighted mean of every kept prediction for it. A reply that
    /// starts no later than the last one forgets the earlier ones.
    pub fn combine(&mut self, reply: ActionReply) -> ActionReply {
        let now = reply.start_step;
        if self.kept.back().is_some_and(|c| c.start_step >= now) {
            self.kept.clear();
        }
        self.kept.retain(|c| c.start_step + c.actions.len() as u64 > now);
        while self.kept.len() >= MAX_KEPT {
            self.kept.pop_front();
        }
        let len = reply.actions.len() as u64;
        let (infer_ms, server_ms) = (reply.infer_ms, reply.server_ms);
        self.kept.push_back(reply);
        let mut actions = Vec::with_capacity(len as usize);
        for step in now..now + len {
            let mut sum = [0.0f64; DOF];
            let (mut total, mut oldest) = (0.0, None);
            for c in &self.kept {
                let Some(a) = step.checked_sub(c.start_step).and_then(|i| c.actions.get(i as usize)) else {
                    continue;
                };
                let first = *oldest.get_or_insert(c.start_step);
                let w = (-self.decay_per_step * (c.start_step - first) as f64).exp();
                total += w;
                for (s, v) in sum.iter_mut().zip(a) {
                    *s += w * f64::from(*v);
                }
            }
            actions.push(std::array::from_fn(|d| (sum[d] / total) as f32));
        }
        ActionReply { start_step: now, actions, infer_ms, server_ms }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A constant chunk of `len` steps whose value is its start step.
    fn reply(step: u64, len: usize) -> ActionReply {
        ActionReply { start_step: step, actions: vec![[step as f32; DOF]; len], infer_ms: 0.0, server_ms: None }
    }

    #[test]
    fn each_step_is_the_weighted_mean_of_the_chunks_covering_it() {
        let mut e = TemporalEnsemble::new(0.1).unwrap();
        assert_eq!(e.combine(reply(0, 4)).actions[0][0], 0.0);
        // At step 2: chunks from steps 0 (covers 0..4) and 2 (2..6), weights 1 and e^-0.2.
        let r = e.combine(reply(2, 4));
        let w = (-0.2f64).exp();
        let mixed = (2.0 * w / (1.0 + w)) as f32;
        let got: Vec<f32> = r.actions.iter().map(|a| a[3]).collect();
        assert_eq!((got.len(), r.start_step), (4, 2));
        assert!((got[0] - mixed).abs() < 1e-6 && (got[1] - mixed).abs() < 1e-6, "{got:?}");
        assert_eq!(&got[2..], &[2.0, 2.0], "steps 4 and 5 only the newer chunk covers");
        // At step 6 both earlier chunks have run out.
        assert_eq!(e.combine(reply(6, 4)).actions[0][0], 6.0);
    }

    #[test]
    fn time_going_back_or_a_clear_forgets_the_earlier_chunks() {
        let mut e = TemporalEnsemble::new(ACT_DECAY_PER_STEP).unwrap();
        e.combine(reply(0, 50));
        assert_ne!(e.combine(reply(5, 50)).actions[0][0], 5.0);
        assert_eq!(e.combine(reply(5, 50)).actions[0][0], 5.0, "a second reply for step 5: a new episode");
        e.combine(reply(10, 50));
        e.clear();
        assert_eq!(e.combine(reply(15, 50)).actions[0][0], 15.0, "cleared");
        assert!(TemporalEnsemble::new(-1.0).is_err());
        assert!(TemporalEnsemble::new(f64::NAN).is_err());
    }
}
