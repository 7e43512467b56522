//! `embodirsi bench collect`: demonstration generation without rendering, per subtask:
//! attempts, accepted, acceptance rate, rejections per validator, and accepted demos
//! per core-minute (thread CPU time of the attempts, so the figure does not depend on
//! how many cores ran them).

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use motion::demo::DemoGenerator;
use serde::Serialize;
use sim_twin::{Scene, Station};

use crate::collect::attempts;

/// Figures of one subtask.
#[derive(Clone, Debug, Serialize)]
pub struct TaskFigures {
    /// Task id.
    pub task: String,
    /// Attempts made.
    pub attempts: usize,
    /// Attempts kept.
    pub accepted: usize,
    /// accepted / attempts.
    pub acceptance: f64,
    /// Rejections per validator.
    pub rejected_by: BTreeMap<String, usize>,
    /// The three most frequent rejection details with their counts (to see what to fix).
    pub top_reasons: Vec<(String, usize)>,
    /// Attempts whose stored program was repaired.
    pub repaired: usize,
    /// Thread CPU seconds of all attempts.
    pub cpu_s: f64,
    /// Accepted demonstrations per CPU-minute.
    pub demos_per_core_minute: f64,
    /// Mean simulated demonstration length, s.
    pub mean_demo_s: f64,
    /// Mean wall time per attempt in planning and validation (repairs included), s.
    pub mean_planning_s: f64,
    /// Mean wall time per attempt in execution, s.
    pub mean_execution_s: f64,
}

/// The whole report.
#[derive(Clone, Debug, Serialize)]
pub struct CollectBenchReport {
    /// Scene id.
    pub scene: String,
    /// Threads used.
    pub threads: usize,
    /// Per subtask.
    pub tasks: Vec<TaskFigures>,
    /// Lowest acceptance over the subtasks.
    pub min_acceptance: f64,
    /// All accepted / all CPU minutes.
    pub demos_per_core_minute: f64,
    /// Wall seconds.
    pub wall_s: f64,
}

/// Runs `attempts` attempts of every subtask (or of `only`) of `scene` on `station`.
pub fn run(
    scene: Scene,
    station: Station,
    seed: u64,
    attempts_per_task: usize,
    only: Option<&str>,
    threads: usize,
) -> Result<CollectBenchReport> {
    let t0 = std::time::Instant::now();
    let name = scene.spec.name.clone();
    let settings = control::LoopConfig::default().validate().context("loop configuration")?;
    let generator = DemoGenerator::new(scene, station, settings).context("setting up the demonstration generator")?;
    let indices: Vec<usize> = match only {
        Some(id) => vec![generator.task_index(id)?],
        None => (0..generator.tasks().len()).collect(),
    };
    let bar = indicatif::ProgressBar::new((indices.len() * attempts_per_task) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} attempts {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let numbers: Vec<u64> = (0..attempts_per_task as u64).collect();
    let mut tasks = Vec::new();
    for index in indices {
        let id = generator.tasks()[index].id.clone();
        bar.set_message(id.clone());
        let p0 = |_: u64| BTreeMap::new();
        let results = attempts::run(&generator, index, seed, &numbers, &p0, threads, &|_| bar.inc(1))?;
        let accepted: Vec<_> = results.iter().filter(|t| t.attempt.accepted()).collect();
        let mut rejected_by = BTreeMap::new();
        let mut details: BTreeMap<String, usize> = BTreeMap::new();
        for t in &results {
            if let Err(r) = &t.attempt.outcome {
                *rejected_by.entry(r.validator.as_str().to_string()).or_insert(0) += 1;
                *details.entry(format!("{}: {}", r.validator.as_str(), r.detail)).or_insert(0) += 1;
            }
        }
        let cpu_s: f64 = results.iter().map(|t| t.cpu_s).sum();
        let demo_s: f64 = accepted.iter().filter_map(|t| t.attempt.program.as_ref()).map(|p| p.duration_s()).sum();
        tasks.push(TaskFigures {
            task: id,
            attempts: results.len(),
            accepted: accepted.len(),
            acceptance: accepted.len() as f64 / results.len().max(1) as f64,
            rejected_by,
            top_reasons: {
                let mut d: Vec<(String, usize)> = details.into_iter().collect();
                d.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
                d.truncate(3);
                d
            },
            repaired: results.iter().filter(|t| t.attempt.repaired).count(),
            cpu_s,
            demos_per_core_minute: accepted.len() as f64 / (cpu_s / 60.0).max(1e-9),
            mean_demo_s: demo_s / accepted.len().max(1) as f64,
            mean_planning_s: results.iter().map(|t| t.attempt.planning_s).sum::<f64>() / results.len().max(1) as f64,
            mean_execution_s: results.iter().map(|t| t.attempt.execution_s).sum::<f64>() / results.len().max(1) as f64,
        });
    }
    bar.finish_and_clear();
    let total_accepted: usize = tasks.iter().map(|t| t.accepted).sum();
    let total_cpu: f64 = tasks.iter().map(|t| t.cpu_s).sum();
    Ok(CollectBenchReport {
        scene: name,
        threads,
        min_acceptance: tasks.iter().map(|t| t.acceptance).fold(1.0, f64::min),
        demos_per_core_minute: total_accepted as f64 / (total_cpu / 60.0).max(1e-9),
        tasks,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// The readable table.
pub fn table(r: &CollectBenchReport) -> String {
    let mut out =
        format!("demonstrations of {} (no rendering), {} threads, {:.0} s wall\n\n", r.scene, r.threads, r.wall_s);
    out += &format!(
        "{:<8}{:>9}{:>10}{:>8}{:>10}{:>12}{:>9}{:>8}{:>8}  {}\n",
        "task", "attempts", "accepted", "rate", "repaired", "demos/cpu-m", "demo s", "plan s", "exec s", "rejections"
    );
    for t in &r.tasks {
        let rej = t.rejected_by.iter().map(|(k, n)| format!("{k} {n}")).collect::<Vec<_>>().join(", ");
        out += &format!(
            "{:<8}{:>9}{:>10}{:>7.0}%{:>10}{:>12.1}{:>9.1}{:>8.2}{:>8.2}  {}\n",
            t.task,
            t.attempts,
            t.accepted,
            100.0 * t.acceptance,
            t.repaired,
            t.demos_per_core_minute,
            t.mean_demo_s,
            t.mean_planning_s,
            t.mean_execution_s,
            if rej.is_empty() { "-".to_string() } else { rej }
        );
        for (reason, n) in &t.top_reasons {
            out += &format!("{:<8}x{n:<3} {reason}\n", "");
        }
    }
    out += &format!(
        "\nlowest acceptance {:.0}% (target >= 90% on every subtask); {:.1} accepted demos per core-minute (target >= 60)\n",
        100.0 * r.min_acceptance,
        r.demos_per_core_minute
    );
    out
}
