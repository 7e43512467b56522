//! Running demonstration attempts in parallel with results that do not depend on the
//! thread count: every attempt's seed comes from (collection seed, task, attempt
//! number), attempts are handed out in order, and results are put back in order.

use std::collections::BTreeMap;

use anyhow::Result;
use motion::demo::{Attempt, DemoGenerator};
use serde::Serialize;
use sim_twin::reset_sampler::ResetRange;

pub use motion::demo::attempt_seed;

/// One attempt and the CPU it took.
pub struct Timed {
    /// The attempt.
    pub attempt: Attempt,
    /// Its attempt number within the task.
    pub number: u64,
    /// Thread CPU seconds.
    pub cpu_s: f64,
}

/// The reset ranges of one attempt number (the collection distribution's draw).
pub type RangesFor<'a> = dyn Fn(u64) -> BTreeMap<String, ResetRange> + Sync + 'a;

/// Runs attempts `numbers` of task `index` on `threads` threads, attempt `k` inside
/// `ranges(k)`; results in the order of `numbers`. `progress` is called once per
/// finished attempt.
#[allow(clippy::too_many_arguments)] // each is one independent input of the batch
pub fn run(
    generator: &DemoGenerator,
    index: usize,
    seed: u64,
    numbers: &[u64],
    ranges: &RangesFor<'_>,
    threads: usize,
    progress: &(dyn Fn(&Attempt) + Sync),
) -> Result<Vec<Timed>> {
    let task = generator.tasks()[index].id.clone();
    // An attempt's own error is its result; the batch goes on.
    batch::pool::map_in_order(
        numbers.len(),
        threads,
        "attempt",
        || Ok(()),
        |_, i| {
            let number = numbers[i];
            let t0 = control::cpu_time::thread_cpu_seconds();
            let r = generator
                .attempt(index, attempt_seed(seed, &task, number), &ranges(number))
                .map_err(anyhow::Error::from)
                .map(|attempt| Timed { attempt, number, cpu_s: control::cpu_time::thread_cpu_seconds() - t0 });
            if let Ok(t) = &r {
                progress(&t.attempt);
            }
            Ok(r)
        },
    )?
    .into_iter()
    .collect()
}

/// One line of the attempt log (`attempts.jsonl` beside the dataset).
#[derive(Clone, Debug, Serialize)]
pub struct AttemptLog {
    /// Task id.
    pub task: String,
    /// Attempt number within the task.
    pub attempt: u64,
    /// Configuration id: scene, task and reset seed.
    pub config_id: String,
    /// Reset seed.
    pub seed: u64,
    /// The reset draw per group: dx, dy (m), dyaw (rad).
    pub reset: BTreeMap<String, [f64; 3]>,
    /// Kept?
    pub accepted: bool,
    /// The validator that rejected it (`planning`, `mesh`, `view`, `motion`, `exec`).
    pub rejected_by: Option<String>,
    /// What it saw.
    pub detail: Option<String>,
    /// True when the stored program was repaired for this reset.
    pub repaired: bool,
    /// Episode index in the dataset, when recorded.
    pub episode_index: Option<usize>,
    /// Thread CPU seconds.
    pub cpu_s: f64,
    /// The hard region of the collection distribution it was drawn from (`None`: p_0).
    pub hard_region: Option<usize>,
    /// The largest joint offset of its reach's DART detour, rad (absent when the
    /// collection was not perturbed; `collect --perturb-rad`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detour_peak_rad: Option<f64>,
}

impl AttemptLog {
    /// The log line of an attempt.
    pub fn of(scene: &str, t: &Timed) -> AttemptLog {
        let a = &t.attempt;
        AttemptLog {
            task: a.task.clone(),
            attempt: t.number,
            config_id: config_id(scene, &a.task, a.seed),
            seed: a.seed,
            reset: a.reset.offsets(),
            accepted: a.accepted(),
            rejected_by: a.outcome.as_ref().err().map(|r| r.validator.as_str().to_string()),
            detail: a.outcome.as_ref().err().map(|r| r.detail.clone()),
            repaired: a.repaired,
            episode_index: None,
            cpu_s: t.cpu_s,
            hard_region: None,
            detour_peak_rad: a
                .program
                .as_ref()
                .filter(|p| !p.perturbation.is_empty())
                .map(|p| p.perturbation.iter().flat_map(|v| v.0).fold(0.0, |m: f64, x| m.max(x.abs()))),
        }
    }
}

/// `s1_office/S1-2/1234abcd`.
pub fn config_id(scene: &str, task: &str, seed: u64) -> String {
    format!("{scene}/{task}/{seed:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attempt_seeds_differ_per_task_and_attempt_and_repeat() {
        let a = attempt_seed(7, "S1-1", 0);
        assert_eq!(a, attempt_seed(7, "S1-1", 0));
        assert_ne!(a, attempt_seed(7, "S1-1", 1));
        assert_ne!(a, attempt_seed(7, "S1-2", 0));
        assert_ne!(a, attempt_seed(8, "S1-1", 0));
    }
}
