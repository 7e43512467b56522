//! Advantage annotation (paper eq. td_advantage, after RECAP):
//! `A_t = R_t^(n) + V(o_{t+n}, l) - V(o_t, l)`, `z_t = 1[A_t > delta]`, with
//! `R = 0` and `n = 50` by default as the paper's implementation sets them. Near the end
//! of an episode `t + n` is clamped to its last frame. `delta` is per task: a fixed value
//! or a quantile of that task's advantages. The value model's training targets are the
//! normalized negative steps-to-success of RECAP ([`value_targets`]).
//!
//! The built-in policy takes `z` as an input flag; external VLAs take it as text appended
//! to the instruction ([`conditioned_instruction`]); at test time the condition is positive.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Look-ahead of the paper, frames (1 s at 50 Hz).
pub const DEFAULT_N: usize = 50;

/// How `delta` is chosen per task.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Threshold {
    /// The same value for every task.
    Value(f64),
    /// This quantile (0..1) of the task's advantages (0.7: the top 30 % positive).
    Quantile(f64),
}

/// `A_t` for one episode's values `V(o_t, l)` (frame order), look-ahead `n`, and the
/// per-frame rewards summed over the look-ahead (`None`: R = 0).
pub fn td_advantages(values: &[f64], n: usize, rewards: Option<&[f64]>) -> Vec<f64> {
    let last = values.len().saturating_sub(1);
    (0..values.len())
        .map(|t| {
            let ahead = (t + n).min(last);
            let r: f64 = rewards.map_or(0.0, |r| r[t..ahead.min(r.len())].iter().sum());
            r + values[ahead] - values[t]
        })
        .collect()
}

/// The `q`-quantile of `x` with linear interpolation between order statistics (numpy's
/// default); `None` for no data or `q` outside [0, 1].
pub fn quantile(x: &[f64], q: f64) -> Option<f64> {
    if x.is_empty() || !(0.0..=1.0).contains(&q) || x.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    let pos = q * (s.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Some(s[lo] + (pos - lo as f64) * (s[hi] - s[lo]))
}

/// `delta` per task from every frame's advantage of that task.
pub fn thresholds(by_task: &BTreeMap<String, Vec<f64>>, threshold: Threshold) -> Result<BTreeMap<String, f64>, String> {
    by_task
        .iter()
        .map(|(task, a)| {
            let delta = match threshold {
                Threshold::Value(v) if v.is_finite() => v,
                Threshold::Value(v) => return Err(format!("threshold value {v} is not finite")),
                Threshold::Quantile(q) => {
                    quantile(a, q).ok_or_else(|| format!("task {task:?}: no quantile {q} of {} advantages", a.len()))?
                }
            };
            Ok((task.clone(), delta))
        })
        .collect()
}

/// `z_t = 1[A_t > delta]`.
pub fn labels(advantages: &[f64], delta: f64) -> Vec<bool> {
    advantages.iter().map(|a| *a > delta).collect()
}

/// The condition as text, as the paper gives it to external VLAs.
pub fn condition_text(positive: bool) -> &'static str {
    if positive { "Advantage: positive" } else { "Advantage: negative" }
}

/// The instruction with the condition appended (`"Put the pen in the cup. Advantage: positive"`).
pub fn conditioned_instruction(instruction: &str, positive: bool) -> String {
    format!("{} {}", instruction.trim_end(), condition_text(positive))
}

/// Value targets of one episode of `len` frames (RECAP): a successful episode's frame t
/// is `-(len - 1 - t) / horizon` (steps still to success, normalized, clamped to -1);
/// every frame of a failed or unjudged episode is -1.
pub fn value_targets(len: usize, success: bool, horizon: usize) -> Vec<f64> {
    let h = horizon.max(1) as f64;
    (0..len).map(|t| if success { (-((len - 1 - t) as f64) / h).max(-1.0) } else { -1.0 }).collect()
}

/// Intervention-aware labels (RECAP's rule for corrected episodes): a frame that a
/// correction or an operator commanded is positive, and the policy's own frames right
/// before an intervention took over (back to the episode's start or the previous
/// hand-back) are negative: the monitor or the operator judged that stretch failing,
/// which a value model trained on little data does not see. Every other frame keeps its
/// `z`. `sources[t]` is who commanded frame `t`.
pub fn mark_interventions(z: &mut [bool], sources: &[control::Source]) {
    use control::Source;
    let intervening = |s: Source| matches!(s, Source::Recovery | Source::Operator);
    let mut autonomous_from = 0;
    for t in 0..z.len().min(sources.len()) {
        match sources[t] {
            s if intervening(s) => {
                if t > 0 && !intervening(sources[t - 1]) {
                    for zi in &mut z[autonomous_from..t] {
                        *zi = false;
                    }
                }
                z[t] = true;
                autonomous_from = t + 1;
            }
            Source::Policy => {}
            // Holds and stops are not the policy's choices: they end its stretch.
            _ => autonomous_from = t + 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corrections_are_positive_and_the_policy_stretch_before_them_negative() {
        use control::Source::{Hold, Policy as P, Recovery as R};
        let sources = [Hold, P, P, P, R, R, P, P, R, P, P];
        let mut z = vec![true, true, false, true, false, true, true, false, false, true, false];
        mark_interventions(&mut z, &sources);
        // The hold keeps its label; P before each R is negative; R positive; the last
        // policy stretch (no intervention after it) keeps its labels.
        assert_eq!(z, vec![true, false, false, false, true, true, false, false, true, true, false]);
        // No intervention: nothing changes.
        let mut z2 = vec![true, false, true];
        mark_interventions(&mut z2, &[P, P, P]);
        assert_eq!(z2, vec![true, false, true]);
    }

    #[test]
    fn advantages_match_a_hand_computed_example() {
        // V = 0, 0.1, 0.3, 0.6, 1.0; n = 2: A_t = V(min(t+2, 4)) - V(t).
        let v = [0.0, 0.1, 0.3, 0.6, 1.0];
        let a = td_advantages(&v, 2, None);
        let want = [0.3, 0.5, 0.7, 0.4, 0.0];
        for (x, w) in a.iter().zip(want) {
            assert!((x - w).abs() < 1e-12, "{a:?}");
        }
        assert_eq!(labels(&a, 0.45), vec![false, true, true, false, false]);
        // With a reward of 0.1 per frame: R_t^(2) adds the rewards of frames t, t+1.
        let r = [0.1; 5];
        let with_r = td_advantages(&v, 2, Some(&r));
        assert!((with_r[0] - 0.5).abs() < 1e-12 && (with_r[3] - 0.5).abs() < 1e-12 && with_r[4].abs() < 1e-12);
    }

    #[test]
    fn per_task_thresholds_take_the_quantile_of_that_task() {
        let mut by = BTreeMap::new();
        by.insert("S1-1".to_string(), vec![0.3, 0.5, 0.7, 0.4, 0.0]);
        by.insert("S1-2".to_string(), vec![1.0, 2.0]);
        let d = thresholds(&by, Threshold::Quantile(0.5)).unwrap();
        assert!((d["S1-1"] - 0.4).abs() < 1e-12);
        assert!((d["S1-2"] - 1.5).abs() < 1e-12);
        assert_eq!(thresholds(&by, Threshold::Value(0.2)).unwrap()["S1-2"], 0.2);
        assert!(thresholds(&by, Threshold::Quantile(1.5)).is_err());
    }

    #[test]
    fn value_targets_count_steps_to_success_and_failures_are_worst() {
        assert_eq!(value_targets(3, true, 4), vec![-0.5, -0.25, 0.0]);
        assert_eq!(value_targets(2, false, 4), vec![-1.0, -1.0]);
        assert_eq!(
            conditioned_instruction("Put the pen in the cup.", true),
            "Put the pen in the cup. Advantage: positive"
        );
    }
}
