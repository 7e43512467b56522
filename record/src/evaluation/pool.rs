//! Pooling whole evaluations (campaigns on the robot over several days or robots, or
//! twin evaluations) into one report: every trial of every report, in the order given,
//! the table recomputed over them. Reports of different policies, settings or scenes
//! are refused unless mixing is asked for; a shard's report is refused (its evaluation
//! is joined by [`super::shards::merge`]), and so is a report given twice.

use std::collections::{BTreeMap, BTreeSet};

use super::{EvaluationReport, summarize};

/// Why reports do not pool.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PoolError {
    /// No report was given.
    #[error("no reports to pool")]
    Empty,
    /// A report holds one shard of an evaluation.
    #[error("report {0} is one shard of an evaluation: join its shards with `report merge-shards` first")]
    Shard(usize),
    /// A report differs from the first in what was evaluated or how.
    #[error(
        "report {index} is of another {what} ({theirs:?}, the first report's {ours:?}); pass --allow-mixed to pool them anyway"
    )]
    Mismatch {
        /// Which report (0-based, in the order given).
        index: usize,
        /// `policy`, `setting` or `scene`.
        what: &'static str,
        /// The first report's value.
        ours: String,
        /// This report's.
        theirs: String,
    },
    /// The same trials twice: they would count twice.
    #[error("report {index} holds the same trials as report {first}: it would count twice")]
    Twice {
        /// The later report.
        index: usize,
        /// The earlier one.
        first: usize,
    },
}

fn scenes(r: &EvaluationReport) -> String {
    r.trials.iter().map(|t| t.scene.as_str()).collect::<BTreeSet<_>>().into_iter().collect::<Vec<_>>().join(", ")
}

/// Pools `reports` (see the module docs). Each task's trials are numbered again from 0
/// in the order given (each keeps its seed and reset). With `allow_mixed`, the pooled
/// report names every policy and setting it holds.
pub fn pool(reports: Vec<EvaluationReport>, allow_mixed: bool) -> Result<EvaluationReport, PoolError> {
    let first = reports.first().ok_or(PoolError::Empty)?;
    let (policy, setting, scene) = (first.policy.clone(), first.setting.clone(), scenes(first));
    for (index, r) in reports.iter().enumerate() {
        if r.shard.is_some() {
            return Err(PoolError::Shard(index));
        }
        if let Some(first) = reports[..index].iter().position(|e| !e.trials.is_empty() && e.trials == r.trials) {
            return Err(PoolError::Twice { index, first });
        }
        if allow_mixed {
            continue;
        }
        for (what, ours, theirs) in [
            ("policy", &policy, r.policy.clone()),
            ("setting", &setting, r.setting.clone()),
            ("scene", &scene, scenes(r)),
        ] {
            if *ours != theirs {
                return Err(PoolError::Mismatch { index, what, ours: ours.clone(), theirs });
            }
        }
    }
    let distinct = |f: fn(&EvaluationReport) -> &str| {
        let mut seen: Vec<&str> = Vec::new();
        for r in &reports {
            if !seen.contains(&f(r)) {
                seen.push(f(r));
            }
        }
        seen.join(" + ")
    };
    let (policy, setting) = (distinct(|r| &r.policy), distinct(|r| &r.setting));
    let mut numbers: BTreeMap<(String, String), u32> = BTreeMap::new();
    let mut trials = Vec::new();
    for r in reports {
        for mut t in r.trials {
            let n = numbers.entry((t.scene.clone(), t.task.clone())).or_default();
            t.trial = *n;
            *n += 1;
            trials.push(t);
        }
    }
    Ok(summarize(&policy, &setting, trials))
}

#[cfg(test)]
mod tests {
    use super::super::Trial;
    use super::*;

    fn report(policy: &str, outcomes: &[(&str, bool)], seed0: u64) -> EvaluationReport {
        let trials = outcomes
            .iter()
            .enumerate()
            .map(|(k, (task, success))| Trial {
                scene: "s1_office".into(),
                task: task.to_string(),
                trial: k as u32,
                success: *success,
                duration_s: 1.0,
                seed: Some(seed0 + k as u64),
                note: String::new(),
                source_in_target_m: None,
                reset: Default::default(),
                reached: None,
            })
            .collect();
        summarize(policy, "robot", trials)
    }

    #[test]
    fn two_days_pool_into_one_table_and_mismatches_are_refused() {
        let monday = report("ckpt-a", &[("S1-1", true), ("S1-1", false), ("S1-2", true)], 0);
        let tuesday = report("ckpt-a", &[("S1-2", false), ("S1-1", true)], 10);
        let pooled = pool(vec![monday.clone(), tuesday.clone()], false).unwrap();
        let rows: Vec<_> = pooled.tasks.iter().map(|t| (t.task.as_str(), t.successes, t.trials)).collect();
        assert_eq!(rows, [("S1-1", 2, 3), ("S1-2", 1, 2)]);
        let numbers: Vec<_> = pooled.trials.iter().map(|t| (t.task.as_str(), t.trial, t.seed)).collect();
        assert_eq!(
            numbers,
            [
                ("S1-1", 0, Some(0)),
                ("S1-1", 1, Some(1)),
                ("S1-2", 0, Some(2)),
                ("S1-2", 1, Some(10)),
                ("S1-1", 2, Some(11))
            ]
        );
        let other = report("ckpt-b", &[("S1-1", true)], 20);
        let e = pool(vec![monday.clone(), other.clone()], false).unwrap_err();
        assert!(matches!(e, PoolError::Mismatch { index: 1, what: "policy", .. }), "{e}");
        assert!(e.to_string().contains("--allow-mixed"));
        let mixed = pool(vec![monday.clone(), other], true).unwrap();
        assert_eq!(mixed.policy, "ckpt-a + ckpt-b");
        assert_eq!(
            pool(vec![monday.clone(), monday.clone()], true).unwrap_err(),
            PoolError::Twice { index: 1, first: 0 }
        );
        let mut shard = tuesday;
        shard.shard = Some(super::super::shards::ShardInfo { index: 0, count: 2, tasks: vec![], episodes: 1 });
        assert_eq!(pool(vec![monday, shard], false).unwrap_err(), PoolError::Shard(1));
        assert_eq!(pool(vec![], false).unwrap_err(), PoolError::Empty);
    }
}
