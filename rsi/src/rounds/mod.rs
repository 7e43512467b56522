//! The RSI loop's rounds (paper Algorithm alg:evolution, sec. 3.3): the budgets of each
//! round, its monitored rollouts with Collaborative Error Correction ([`rollouts`]), and
//! the record of every round's evaluation that the paper's tables are made of
//! ([`RsiReport`], written by [`crate::report`]).
//!
//! The rounds themselves run as the supervisor's skill graph (`supervisor::skill`): R0's
//! demonstrations, training and evaluation, then per round the rollouts of the previous
//! policy, their attribution and the adapted collection distribution `p_{k+1}`, new
//! demonstrations from it, the accumulated data (eq. data_update), its value model and
//! advantage labels, training from the previous checkpoint, and the evaluation;
//! `embodirsi rsi` is a client of that graph.

pub mod rollouts;

use std::path::PathBuf;

use record::evaluation::EvaluationReport;
use serde::{Deserialize, Serialize};

/// The additions of one round, per subtask (table si-tab:data_schedule).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Quota {
    /// Newly generated validated demonstrations (`D_k^new`; R0's initial ones).
    pub new_demos: usize,
    /// Retained rollout-derived episodes (`D_k^roll`).
    pub retained: usize,
}

/// The paper's schedule: R0 50 + 0, R1 100 + 50, R2 100 + 100 (cumulative 50 / 200 / 400).
pub const PAPER_SCHEDULE: [Quota; 3] = [
    Quota { new_demos: 50, retained: 0 },
    Quota { new_demos: 100, retained: 50 },
    Quota { new_demos: 100, retained: 100 },
];

/// The paper's schedule divided by `divisor` (at least one of each).
pub fn scaled_schedule(divisor: usize) -> Vec<Quota> {
    PAPER_SCHEDULE
        .iter()
        .map(|q| Quota {
            new_demos: q.new_demos.div_ceil(divisor.max(1)).max(1),
            retained: if q.retained == 0 { 0 } else { q.retained.div_ceil(divisor.max(1)).max(1) },
        })
        .collect()
}

/// Which arm of the comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Collection {
    /// Rollouts, corrections and the adapted distribution.
    Adaptive,
    /// New `p_0` demonstrations only, matched cumulative budgets.
    Static,
}

/// One round's figures.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RoundResult {
    /// 0 for R0.
    pub round: usize,
    /// Adaptive or static (R0 is shared).
    pub collection: Collection,
    /// Cumulative training episodes per subtask (the budget).
    pub cumulative_per_task: usize,
    /// The checkpoint evaluated.
    pub checkpoint: PathBuf,
    /// Autonomous evaluation.
    pub evaluation: EvaluationReport,
}

/// Every round of one arm of one scene.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RsiReport {
    /// Scene id.
    pub scene: String,
    /// Per round, R0 first.
    pub rounds: Vec<RoundResult>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scaled_schedule_keeps_at_least_one_of_each() {
        assert_eq!(scaled_schedule(1), PAPER_SCHEDULE);
        let tenth = scaled_schedule(10);
        assert_eq!(tenth[0], Quota { new_demos: 5, retained: 0 });
        assert_eq!(tenth[2], Quota { new_demos: 10, retained: 10 });
        assert!(scaled_schedule(1000).iter().all(|q| q.new_demos == 1));
    }
}
