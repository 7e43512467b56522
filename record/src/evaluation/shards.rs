//! Sharded evaluations: shard `i` of `n` runs every `n`-th trial of the evaluation's
//! trial list (task-major, trials in order), so that which trial a shard runs, and its
//! reset seed, do not depend on `n`. [`merge`] joins the shards' reports into the report
//! the whole evaluation on one machine gives, byte for byte.

use serde::{Deserialize, Serialize};

use super::{EvaluationReport, Trial, summarize};

/// Which slice of an evaluation a report holds.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardInfo {
    /// This shard, from 0.
    pub index: u32,
    /// Shards in all.
    pub count: u32,
    /// The whole evaluation's task ids, in its order.
    pub tasks: Vec<String>,
    /// Trials per task in the whole evaluation.
    pub episodes: u32,
}

/// Whether job `job` (its place in the task-major trial list) is shard `index` of
/// `count`'s: every `count`-th job, from `index`.
pub fn owns(index: u32, count: u32, job: usize) -> bool {
    count > 0 && job % count as usize == index as usize
}

impl ShardInfo {
    /// Whether job `job` is this shard's ([`owns`]).
    pub fn owns(&self, job: usize) -> bool {
        owns(self.index, self.count, job)
    }
}

/// Why shards do not merge.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MergeError {
    /// No report was given.
    #[error("no shard reports to merge")]
    Empty,
    /// A report is not a shard's.
    #[error("report {0} is a whole evaluation, not a shard")]
    NotAShard(usize),
    /// The reports are of different evaluations.
    #[error("report {index} is of another evaluation: {what} differs ({ours} against {theirs})")]
    Mismatch {
        /// Which report (0-based, in the order given).
        index: usize,
        /// The field.
        what: &'static str,
        /// The first report's value.
        ours: String,
        /// This report's.
        theirs: String,
    },
    /// A shard came twice, or one is missing.
    #[error("shard {shard} of {count} is {problem}")]
    Shards {
        /// Shard index.
        shard: u32,
        /// Shards in all.
        count: u32,
        /// `missing` or `given twice`.
        problem: &'static str,
    },
    /// A shard's trials are not the ones it owns.
    #[error("shard {shard} holds {got} trials, its slice has {expected} (was it cut short?)")]
    Trials {
        /// Shard index.
        shard: u32,
        /// Trials it holds.
        got: usize,
        /// Trials its slice has.
        expected: usize,
    },
}

/// Joins every shard of one evaluation into its whole report.
pub fn merge(reports: Vec<EvaluationReport>) -> Result<EvaluationReport, MergeError> {
    let first = reports.first().ok_or(MergeError::Empty)?;
    let info = first.shard.clone().ok_or(MergeError::NotAShard(0))?;
    let (policy, setting) = (first.policy.clone(), first.setting.clone());
    let mut seen = vec![false; info.count as usize];
    for (index, r) in reports.iter().enumerate() {
        let s = r.shard.as_ref().ok_or(MergeError::NotAShard(index))?;
        let mismatch = |what, ours: String, theirs: String| MergeError::Mismatch { index, what, ours, theirs };
        if r.policy != policy {
            return Err(mismatch("policy", policy.clone(), r.policy.clone()));
        }
        if r.setting != setting {
            return Err(mismatch("setting", setting.clone(), r.setting.clone()));
        }
        if (s.count, s.episodes, &s.tasks) != (info.count, info.episodes, &info.tasks) {
            let show = |s: &ShardInfo| format!("{} shards of {} x {:?}", s.count, s.episodes, s.tasks);
            return Err(mismatch("plan", show(&info), show(s)));
        }
        let slot = seen.get_mut(s.index as usize).ok_or(MergeError::Shards {
            shard: s.index,
            count: s.count,
            problem: "beyond the count",
        })?;
        if std::mem::replace(slot, true) {
            return Err(MergeError::Shards { shard: s.index, count: s.count, problem: "given twice" });
        }
        let jobs = info.tasks.len() * info.episodes as usize;
        let expected = (0..jobs).filter(|j| s.owns(*j)).count();
        if r.trials.len() != expected {
            return Err(MergeError::Trials { shard: s.index, got: r.trials.len(), expected });
        }
    }
    if let Some(missing) = seen.iter().position(|s| !s) {
        return Err(MergeError::Shards { shard: missing as u32, count: info.count, problem: "missing" });
    }
    let place = |t: &Trial| info.tasks.iter().position(|id| *id == t.task).unwrap_or(usize::MAX);
    let mut trials: Vec<Trial> = reports.into_iter().flat_map(|r| r.trials).collect();
    trials.sort_by_key(|t| (place(t), t.trial));
    Ok(summarize(&policy, &setting, trials))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(task: &str, k: u32) -> Trial {
        Trial {
            scene: "s1_office".into(),
            task: task.into(),
            trial: k,
            success: k.is_multiple_of(2),
            duration_s: 1.0,
            seed: Some(u64::from(k)),
            note: String::new(),
            source_in_target_m: None,
            reset: Default::default(),
            reached: None,
        }
    }

    /// The whole evaluation, and its `n` shards as `evaluate` makes them.
    fn split(n: u32) -> (EvaluationReport, Vec<EvaluationReport>) {
        let tasks = vec!["S1-1".to_string(), "S1-2".to_string()];
        let all: Vec<Trial> = tasks.iter().flat_map(|t| (0..3).map(move |k| trial(t, k))).collect();
        let whole = summarize("p", "autonomous", all.clone());
        let shards = (0..n)
            .map(|index| {
                let info = ShardInfo { index, count: n, tasks: tasks.clone(), episodes: 3 };
                let mine = all.iter().enumerate().filter(|(j, _)| info.owns(*j)).map(|(_, t)| t.clone()).collect();
                EvaluationReport { shard: Some(info), ..summarize("p", "autonomous", mine) }
            })
            .collect();
        (whole, shards)
    }

    #[test]
    fn shards_merge_into_the_whole_report_byte_for_byte() {
        for n in [1, 2, 3, 4, 7] {
            let (whole, mut shards) = split(n);
            shards.reverse();
            let merged = merge(shards).unwrap();
            assert_eq!(serde_json::to_string(&merged).unwrap(), serde_json::to_string(&whole).unwrap(), "{n}");
        }
    }

    #[test]
    fn shards_of_different_or_incomplete_evaluations_are_refused() {
        let (_, shards) = split(3);
        assert_eq!(merge(shards[..2].to_vec()), Err(MergeError::Shards { shard: 2, count: 3, problem: "missing" }));
        let twice = vec![shards[0].clone(), shards[0].clone(), shards[1].clone()];
        assert!(merge(twice).unwrap_err().to_string().contains("given twice"));
        let mut other = shards.clone();
        other[1].policy = "q".into();
        assert!(merge(other).unwrap_err().to_string().contains("policy differs"));
        let mut cut = shards.clone();
        cut[2].trials.pop();
        assert!(matches!(merge(cut), Err(MergeError::Trials { shard: 2, got: 1, expected: 2 })));
        let (whole, _) = split(1);
        assert_eq!(merge(vec![whole]), Err(MergeError::NotAShard(0)));
    }
}
