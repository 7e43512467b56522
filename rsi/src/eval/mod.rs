//! Autonomous evaluation (issue "RSI loop", item 7): the policy alone, recovery and
//! operator takeover disabled by the loop's `Evaluation` mode, from evaluation resets
//! drawn from their own seed stream (never the collection's), N episodes per subtask,
//! reported with the paper's statistics (`record::evaluation`).

pub mod ensemble;
pub mod oracle;
pub mod progress;
pub mod rollout;
pub mod watch;

use anyhow::{Result, bail};
use record::evaluation::{EvaluationReport, Trial, summarize};
use sim_twin::{Scene, Station};

use rollout::{ChunkSource, RolloutOptions, rollout, rollout_observed};

pub use sim_twin::reset_sampler::{EVAL_SALT, eval_seed};

/// Makes one worker's policy: loads a checkpoint, or connects to a policy process.
pub type MakePolicy<'a> = dyn Fn() -> Result<Box<dyn ChunkSource>> + Sync + 'a;

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Subtask ids (empty: all of the scene's).
    pub tasks: Vec<String>,
    /// Episodes per subtask.
    pub episodes: u32,
    /// Seed of the evaluation resets.
    pub seed: u64,
    /// Worker threads, each with its own policy.
    pub threads: usize,
    /// How each episode runs.
    pub rollout: RolloutOptions,
    /// Run only shard `index` of `count` (every `count`-th trial of the task-major trial
    /// list, from `index`; [`record::evaluation::shards`]); none: every trial.
    pub shard: Option<Shard>,
    /// A live view that shows one episode at a time in real time (`eval --live`).
    pub watch: Option<std::sync::Arc<watch::Watch>>,
}

pub use crate::shard::Shard;

/// Runs the evaluation; `make_policy` gives each worker its policy (a loaded built-in
/// checkpoint, or a connection to a policy process). `on_trial` sees each trial as it
/// ends (progress bars).
pub fn evaluate(
    scene: &Scene,
    station: &Station,
    policy_name: &str,
    options: &EvalOptions,
    make_policy: &MakePolicy<'_>,
    on_trial: &(dyn Fn(&Trial) + Sync),
) -> Result<EvaluationReport> {
    let tasks: Vec<_> = if options.tasks.is_empty() {
        scene.spec.tasks.clone()
    } else {
        let mut picked = Vec::new();
        for id in &options.tasks {
            let Some(t) = scene.spec.tasks.iter().find(|t| t.id.eq_ignore_ascii_case(id)) else {
                let ids: Vec<_> = scene.spec.tasks.iter().map(|t| t.id.as_str()).collect();
                bail!("scene {} has no task {id} (it has {})", scene.spec.name, ids.join(", "));
            };
            picked.push(t.clone());
        }
        picked
    };
    let all: Vec<(usize, u32)> = (0..tasks.len()).flat_map(|t| (0..options.episodes).map(move |k| (t, k))).collect();
    // A shard's trials keep their numbers and seeds: they do not depend on the count.
    let jobs: Vec<(usize, u32)> =
        all.iter().enumerate().filter(|(j, _)| options.shard.is_none_or(|s| s.owns(*j))).map(|(_, job)| *job).collect();
    let shard = options.shard.map(|s| record::evaluation::shards::ShardInfo {
        index: s.index(),
        count: s.count(),
        tasks: tasks.iter().map(|t| t.id.clone()).collect(),
        episodes: options.episodes,
    });
    let trials = batch::pool::map_in_order(jobs.len(), options.threads, "evaluation", make_policy, |policy, i| {
        let (t, k) = jobs[i];
        let task = &tasks[t];
        let seed = eval_seed(options.seed, &task.id, u64::from(k));
        let out = watch::with_view(
            options.watch.as_deref(),
            || format!("{} #{k}", task.id),
            |observe| match observe {
                Some(o) => rollout_observed(scene, station, task, seed, policy.as_mut(), &options.rollout, o),
                None => rollout(scene, station, task, seed, policy.as_mut(), &options.rollout),
            },
        )?;
        // A result that is not the policy's alone must never be reported.
        if out.interventions > 0 {
            bail!(
                "{} episode {k}: {} ticks ran under recovery or the operator in an evaluation",
                task.id,
                out.interventions
            );
        }
        let trial = Trial {
            scene: scene.spec.name.clone(),
            task: task.id.clone(),
            trial: k,
            success: out.success,
            duration_s: out.seconds,
            seed: Some(seed),
            note: out.reason,
            source_in_target_m: Some(out.source_in_target),
            reset: out.reset,
            reached: out.reached,
        };
        on_trial(&trial);
        Ok(trial)
    })?;
    // Job order, whatever thread ran what: the report is thread-count independent.
    Ok(EvaluationReport { shard, ..summarize(policy_name, &setting(&options.rollout), trials) })
}

/// Writes the report's human views into `dir`: `report.md` (the table and how the
/// failures ended) and `resets.png` (every trial over its source's reset range), as
/// `eval`, `bench learn` and the RSI loop's evaluations leave them.
pub fn write_views(report: &EvaluationReport, scene: &Scene, dir: &std::path::Path) -> Result<()> {
    std::fs::write(dir.join("report.md"), record::evaluation::markdown(report))?;
    batch::reset_map::reset_map(report, scene, &dir.join("resets.png"))?;
    Ok(())
}

/// The report's `setting`: the protocol, and how the policy was asked where that is not
/// whole chunks as they came (a figure depends on it).
pub fn setting(rollout: &RolloutOptions) -> String {
    let mut s = String::from("autonomous (policy only)");
    if let Some(n) = rollout.replan_steps {
        s.push_str(&format!(", asked every {n} steps"));
    }
    if let Some(m) = rollout.temporal_ensemble {
        s.push_str(&format!(", temporal ensemble m = {m}"));
    }
    if rollout.latency_steps > 0 {
        s.push_str(&format!(", replies {} steps late", rollout.latency_steps));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_setting_says_how_the_policy_was_asked() {
        assert_eq!(setting(&RolloutOptions::default()), "autonomous (policy only)");
        let asked = RolloutOptions { replan_steps: Some(10), temporal_ensemble: Some(0.01), ..Default::default() };
        assert_eq!(setting(&asked), "autonomous (policy only), asked every 10 steps, temporal ensemble m = 0.01");
        let late = RolloutOptions { latency_steps: 2, ..Default::default() };
        assert_eq!(setting(&late), "autonomous (policy only), replies 2 steps late");
    }
}
