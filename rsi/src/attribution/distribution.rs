//! Eq. collection_distribution: `p_{k+1}(c) = (1 - alpha) p_0(c) + alpha p_hard,k(c)`.
//!
//! `p_0` is the scene's reset distribution (uniform in every group's range); `p_hard,k`
//! draws one selected cell of the task's grids, weighted by its attributed failures
//! `U_b`, and restricts that subject's group to the cell's range (the other groups stay
//! in their full ranges). Which component an attempt uses is decided by a hash of
//! (collection seed, task, attempt number), so collection stays deterministic and
//! thread-count independent. Only training collection uses it: evaluation resets never
//! change.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use sim_twin::reset_sampler::ResetRange;

use super::grid::SubjectGrid;

/// One weak region of one task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HardRegion {
    /// The reset group it restricts.
    pub group: String,
    /// The restricted range.
    pub range: ResetRange,
    /// Its weight in `p_hard` (the cell's attributed failures).
    pub weight: f64,
}

/// The next round's collection distribution.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CollectionDistribution {
    /// Mixture weight of the hard component, in [0, 1].
    pub alpha: f64,
    /// Weak regions per task (a task without any draws from `p_0` only).
    pub hard: BTreeMap<String, Vec<HardRegion>>,
}

fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn unit(z: u64) -> f64 {
    (z >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

impl CollectionDistribution {
    /// `p_0` alone (R0, and the static baseline in every round).
    pub fn base() -> Self {
        CollectionDistribution::default()
    }

    /// The mixture from the selected cells of `grids`.
    pub fn from_grids(grids: &[SubjectGrid], alpha: f64) -> Self {
        let mut hard: BTreeMap<String, Vec<HardRegion>> = BTreeMap::new();
        for g in grids {
            for c in g.selected() {
                hard.entry(g.task.clone()).or_default().push(HardRegion {
                    group: g.group.clone(),
                    range: c.range,
                    weight: f64::from(c.u),
                });
            }
        }
        CollectionDistribution { alpha: alpha.clamp(0.0, 1.0), hard }
    }

    /// The restricted ranges for attempt `k` of `task` under collection seed `seed`, and
    /// which hard region it drew (`None`: `p_0`).
    pub fn ranges_for(&self, seed: u64, task: &str, k: u64) -> (BTreeMap<String, ResetRange>, Option<usize>) {
        let Some(regions) = self.hard.get(task).filter(|r| !r.is_empty()) else { return (BTreeMap::new(), None) };
        let h = mix(motion::demo::attempt_seed(seed ^ 0x4841_5244, task, k));
        if unit(h) >= self.alpha {
            return (BTreeMap::new(), None);
        }
        let total: f64 = regions.iter().map(|r| r.weight.max(0.0)).sum();
        let mut pick = unit(mix(h)) * total;
        let mut chosen = regions.len() - 1;
        for (i, r) in regions.iter().enumerate() {
            if pick < r.weight.max(0.0) {
                chosen = i;
                break;
            }
            pick -= r.weight.max(0.0);
        }
        let r = &regions[chosen];
        ([(r.group.clone(), r.range)].into_iter().collect(), Some(chosen))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mixture_draws_the_hard_component_with_probability_alpha_weighted_by_failures() {
        let range = |x0: f64| ResetRange { x: [x0, x0 + 0.01], y: [0.0, 0.01], yaw: [0.0, 0.0] };
        let mut hard = BTreeMap::new();
        hard.insert(
            "T".to_string(),
            vec![
                HardRegion { group: "a".into(), range: range(0.0), weight: 3.0 },
                HardRegion { group: "b".into(), range: range(0.02), weight: 1.0 },
            ],
        );
        let d = CollectionDistribution { alpha: 0.5, hard };
        let n = 20_000;
        let (mut base, mut first, mut second) = (0, 0, 0);
        for k in 0..n {
            match d.ranges_for(7, "T", k) {
                (r, None) => {
                    assert!(r.is_empty());
                    base += 1;
                }
                (r, Some(0)) => {
                    assert_eq!(r["a"], range(0.0));
                    first += 1;
                }
                (r, Some(_)) => {
                    assert_eq!(r["b"], range(0.02));
                    second += 1;
                }
            }
        }
        let f = |c: i32| c as f64 / n as f64;
        assert!((f(base) - 0.5).abs() < 0.02, "{base}");
        assert!((f(first) - 0.375).abs() < 0.02 && (f(second) - 0.125).abs() < 0.02, "{first} {second}");
        // Deterministic, and p_0 only for tasks without weak regions or at alpha 0.
        assert_eq!(d.ranges_for(7, "T", 5), d.ranges_for(7, "T", 5));
        assert_eq!(d.ranges_for(7, "other", 5), (BTreeMap::new(), None));
        let zero = CollectionDistribution { alpha: 0.0, ..d.clone() };
        assert!((0..100).all(|k| zero.ranges_for(7, "T", k).1.is_none()));
    }
}
