//! `embodirsi rollouts` and `embodirsi attribute`: the RSI round's monitored rollouts and
//! their attribution as commands of their own, so that a supervisor (or a person) runs a
//! round as separate jobs, around a built-in checkpoint or a lab's policy server.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use rsi::attribution::distribution::CollectionDistribution;
use rsi::attribution::grid::{GridSettings, SubjectGrid, full_ranges, grids};
use rsi::eval::rollout::RolloutOptions;
use rsi::monitored::MonitoredOptions;
use rsi::rounds::rollouts::{self, RolloutPlan};

use super::{EnsembleFlag, emit, parse_ensemble};

/// The summary `rollouts` writes beside its dataset.
pub const ROLLOUT_SUMMARY: &str = "summary.json";
/// The collection distribution `attribute` writes (`collect --distribution` reads it).
pub const DISTRIBUTION: &str = "distribution.json";

#[derive(clap::Args, Debug)]
pub struct RolloutsArgs {
    /// Scene id (s1, s2, s3) or a scene TOML file.
    #[arg(long)]
    pub(crate) scene: String,
    /// Only this subtask; every subtask of the scene otherwise.
    #[arg(long)]
    pub(crate) task: Option<String>,
    /// The policy rolled out: a built-in checkpoint folder, `ws://HOST:PORT` (an openpi
    /// policy server: a lab's own model gets the same monitor and corrections) or
    /// `shm:NAME`.
    #[arg(long)]
    pub(crate) policy: String,
    /// A file holding the API key for an openpi server (`Authorization: Api-Key`), only
    /// its owner may read it (default: the EMBODIRSI_API_KEY environment variable).
    #[arg(long, value_name = "FILE")]
    pub(crate) api_key_file: Option<PathBuf>,
    /// Monitored rollouts per subtask.
    #[arg(long, default_value_t = 10)]
    pub(crate) per_task: usize,
    /// Successful episodes (corrected ones included) kept in the dataset per subtask, at
    /// most (the round's retained quota, `D_k^roll`).
    #[arg(long, default_value_t = 5)]
    pub(crate) retain: usize,
    /// Seed of the rollout resets (their stream never meets collection's or evaluation's).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Round number written to the kept episodes.
    #[arg(long, default_value_t = 1)]
    pub(crate) round: u32,
    /// Camera image side the policy sees, px; also the recorded episodes' unless
    /// --record-image-size.
    #[arg(long, default_value_t = 96)]
    pub(crate) image_size: usize,
    /// Camera image side of the kept episodes, px (default: --image-size): the
    /// demonstrations' size, so that a round's data merges with them.
    #[arg(long)]
    pub(crate) record_image_size: Option<usize>,
    /// Give up on a rollout after this many simulated seconds.
    #[arg(long, default_value_t = 20.0)]
    pub(crate) max_seconds: f64,
    /// Policy steps (50 Hz) executed from each chunk before the next request (default:
    /// 10 for a built-in checkpoint, with temporal ensembling; the whole chunk for a
    /// remote policy).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub(crate) replan_steps: Option<u64>,
    /// Temporal ensembling (ACT) of the replies, or `off` (default: 0.01 for a built-in
    /// checkpoint, off for a remote policy).
    #[arg(long, value_name = "M|off", value_parser = parse_ensemble)]
    pub(crate) temporal_ensemble: Option<EnsembleFlag>,
    /// What a correction provides: continue (the remaining program) or entry-to-grasp.
    #[arg(long, value_enum, default_value_t = rsi::recovery::CorrectionMode::Continue)]
    pub(crate) correction: rsi::recovery::CorrectionMode,
    /// In a correction, the arm that would hold stands aside (up and home on a planned
    /// path, then the rest is planned again) when it is within 1 cm of the object or
    /// blocks every plan. Off by default (docs/results/rsi-loop.md says why).
    #[arg(long)]
    pub(crate) stand_aside: bool,
    /// A VLM judge process for failure attribution (JSON lines on stdin/stdout, see
    /// rsi::monitor::judge); the programmatic attributor otherwise.
    #[arg(long)]
    pub(crate) judge: Option<String>,
    /// Parallel rollouts (built-in checkpoints; a remote policy is asked one at a time).
    /// The dataset does not depend on it.
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// The station file of a lab's own layout, instead of the default layout of --arm.
    #[arg(long, value_name = "FILE", conflicts_with = "arm")]
    pub(crate) station: Option<PathBuf>,
    /// New folder: `data/` (the kept episodes, LeRobot v3.0), `rollouts.jsonl` (every
    /// rollout's record, its final failure attributed) and `summary.json`.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Run one shard: every --num-shards-th rollout of the task-major list, from this
    /// index (each rollout keeps its number and reset seed; the shard keeps every
    /// success). Default with --num-shards: SLURM_ARRAY_TASK_ID, or a Kubernetes Indexed
    /// Job's JOB_COMPLETION_INDEX. `embodirsi merge-rollouts` joins the shards into the
    /// one-process folder.
    #[arg(long, requires = "num_shards")]
    pub(crate) shard_index: Option<u32>,
    /// Shards the rollouts are split into.
    #[arg(long)]
    pub(crate) num_shards: Option<u32>,
    #[command(flatten)]
    pub(crate) watch: super::WatchFlags,
}

#[derive(clap::Args, Debug)]
pub struct MergeRolloutsArgs {
    /// New folder for the joined rollouts (`data/`, `rollouts.jsonl`, `summary.json`).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// The shards' `rollouts --num-shards` folders, every one of them once.
    #[arg(required = true)]
    pub(crate) shards: Vec<PathBuf>,
}

pub fn merge_rollouts(args: &MergeRolloutsArgs) -> Result<bool> {
    if args.out.join("data").exists() || args.out.join("rollouts.jsonl").exists() {
        bail!("--out {}: holds rollouts already; name a new folder", args.out.display());
    }
    let summary = rollouts::merge_shards(&args.shards, &args.out)?;
    write_summary(&summary, &args.out)
}

/// Writes `summary.json` into `out` and prints the table and the JSON line.
fn write_summary(summary: &rollouts::RolloutSummary, out: &std::path::Path) -> Result<bool> {
    let path = out.join(ROLLOUT_SUMMARY);
    record::durable::write_atomic(&path, serde_json::to_string_pretty(summary)?.as_bytes())
        .with_context(|| format!("{}", path.display()))?;
    emit(&summary_table(summary, out));
    emit(&serde_json::to_string(summary)?);
    Ok(true)
}

fn summary_table(summary: &rollouts::RolloutSummary, out: &std::path::Path) -> String {
    let mut table = format!("{:<8}{:>10}{:>11}{:>11}{:>10}\n", "task", "rollouts", "successes", "corrected", "kept");
    for t in &summary.tasks {
        table += &format!(
            "{:<8}{:>10}{:>11}{:>11}{:>10}\n",
            t.task, t.rollouts, t.successes, t.corrected_successes, t.retained
        );
    }
    table + &format!("records: {}", out.join("rollouts.jsonl").display())
}

/// Most rollouts per subtask one command runs.
pub const MAX_ROLLOUTS: usize = 100_000;

pub fn rollouts(args: &RolloutsArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let station = super::station(args.station.as_deref(), &args.arm)?;
    super::check_seconds("--max-seconds", args.max_seconds)?;
    if !(1..=MAX_ROLLOUTS).contains(&args.per_task) {
        bail!("--per-task: {} is invalid, expected 1..={MAX_ROLLOUTS}", args.per_task);
    }
    if args.retain > args.per_task {
        bail!("--retain: {} is invalid, expected at most --per-task ({})", args.retain, args.per_task);
    }
    let record_image_size = args.record_image_size.unwrap_or(args.image_size);
    for (flag, px) in [("--image-size", args.image_size), ("--record-image-size", record_image_size)] {
        if !(16..=1024).contains(&px) {
            bail!("{flag}: {px} is invalid, expected 16..=1024 px");
        }
    }
    if args.out.join("data").exists() || args.out.join("rollouts.jsonl").exists() {
        bail!("--out {}: holds rollouts already; name a new folder", args.out.display());
    }
    let key = policy_bridge::openpi::api_key(args.api_key_file.as_deref()).context("--api-key-file")?;
    let (make, builtin) = super::eval::policy_factory(&args.policy, key)?;
    let threads = if builtin { super::threads(args.threads)? } else { 1 };
    let (replan_steps, temporal_ensemble) = super::eval::pacing(builtin, args.replan_steps, args.temporal_ensemble);
    let settings = control::LoopConfig::default().validate().context("loop configuration")?;
    let watch = args.watch.watch(|| Ok(station.clone()))?;
    let generator = motion::demo::DemoGenerator::for_task(scene.clone(), station, settings, args.task.as_deref())
        .with_context(|| format!("--task {}", args.task.as_deref().unwrap_or("(all)")))?;
    let plan = RolloutPlan {
        per_task: args.per_task,
        retain: args.retain,
        seed: args.seed,
        round: args.round,
        image_size: record_image_size,
        monitored: MonitoredOptions {
            rollout: RolloutOptions {
                max_seconds: args.max_seconds,
                image_size: args.image_size,
                replan_steps,
                temporal_ensemble,
                ..Default::default()
            },
            correction: args.correction,
            stand_aside: args.stand_aside,
            watch,
            ..Default::default()
        },
        judge: args.judge.clone(),
        task: args.task.clone(),
        shard: super::shard(args.shard_index, args.num_shards)?,
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let jobs = if args.task.is_some() { 1 } else { generator.tasks().len() } * args.per_task;
    let total = (0..jobs).filter(|j| plan.shard.is_none_or(|s| s.owns(*j))).count() as u64;
    let bar = batch::progress::bar(total, "rolling out", "rollouts");
    let summary = rollouts::run(&generator, make.as_ref(), &args.out, &plan, threads, &|| bar.inc(1))?;
    bar.finish_and_clear();
    write_summary(&summary, &args.out)
}

/// The grid's thresholds and the mixture weight (eq. grid_attribution and
/// collection_distribution), for `attribute` and the RSI loop.
#[derive(clap::Args, Debug, Clone)]
pub struct GridFlags {
    /// Mixture weight alpha of the collection distribution (eq. collection_distribution).
    #[arg(long, default_value_t = 0.5)]
    pub(crate) alpha: f64,
    /// Grid cells per axis (eq. grid_attribution).
    #[arg(long, default_value_t = 3)]
    pub(crate) grid_cells: usize,
    /// Least completed episodes in a cell for it to be selected.
    #[arg(long, default_value_t = 3)]
    pub(crate) grid_min_observations: u32,
    /// Least attributed failures in a cell for it to be selected.
    #[arg(long, default_value_t = 2)]
    pub(crate) grid_min_failures: u32,
    /// Least attribution confidence that counts as a failure of a subject.
    #[arg(long, default_value_t = 0.6)]
    pub(crate) grid_min_confidence: f32,
}

impl GridFlags {
    /// The grid's settings, each flag checked.
    pub(crate) fn settings(&self) -> Result<GridSettings> {
        if !(0.0..=1.0).contains(&self.alpha) {
            bail!("--alpha: {} is invalid, expected a weight in [0, 1]", self.alpha);
        }
        if !(1..=64).contains(&self.grid_cells) {
            bail!("--grid-cells: {} is invalid, expected 1..=64", self.grid_cells);
        }
        if !(0.0..=1.0).contains(&self.grid_min_confidence) {
            bail!("--grid-min-confidence: {} is invalid, expected [0, 1]", self.grid_min_confidence);
        }
        Ok(GridSettings {
            cells: self.grid_cells,
            min_observations: self.grid_min_observations,
            min_failures: self.grid_min_failures,
            min_confidence: self.grid_min_confidence,
            ..GridSettings::default()
        })
    }
}

#[derive(clap::Args, Debug)]
pub struct AttributeArgs {
    /// Scene id (s1, s2, s3) or a scene TOML file (its reset groups span the grids).
    #[arg(long)]
    pub(crate) scene: String,
    /// A `rollouts` folder (its `rollouts.jsonl`).
    #[arg(long)]
    pub(crate) rollouts: PathBuf,
    #[command(flatten)]
    pub(crate) grid: GridFlags,
    /// Folder for `grid.json` (every subject's grid) and `distribution.json` (the next
    /// collection distribution, for `collect --distribution`).
    #[arg(long)]
    pub(crate) out: PathBuf,
}

pub fn attribute(args: &AttributeArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let settings = args.grid.settings()?;
    let records = rollouts::records(&args.rollouts).context("--rollouts")?;
    if records.is_empty() {
        bail!("--rollouts {}: holds no rollout record (did its `rollouts` finish?)", args.rollouts.display());
    }
    let known: Vec<&str> = scene.spec.tasks.iter().map(|t| t.id.as_str()).collect();
    if let Some(r) = records.iter().find(|r| !known.contains(&r.task.as_str())) {
        bail!("--rollouts: a record of task {} is not of scene {} ({})", r.task, scene.spec.name, known.join(", "));
    }
    let g: Vec<SubjectGrid> = grids(&records, &full_ranges(&scene), &settings);
    let distribution = CollectionDistribution::from_grids(&g, args.grid.alpha);
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    record::durable::write_atomic(&args.out.join("grid.json"), serde_json::to_string_pretty(&g)?.as_bytes())?;
    let path = args.out.join(DISTRIBUTION);
    record::durable::write_atomic(&path, serde_json::to_string_pretty(&distribution)?.as_bytes())?;
    let selected: usize = g.iter().map(|g| g.selected().count()).sum();
    let failures = records.iter().filter(|r| r.final_failure()).count();
    emit(&format!(
        "{} rollouts, {failures} final failures; {selected} weak cells selected over {} grids; \
         the next demonstrations draw from them with probability {}: {}",
        records.len(),
        g.len(),
        args.grid.alpha,
        path.display()
    ));
    emit(&serde_json::to_string(&serde_json::json!({
        "rollouts": records.len(), "final_failures": failures, "selected_cells": selected,
        "distribution": path,
    }))?);
    Ok(true)
}

/// Reads a distribution `attribute` wrote (for `collect --distribution`), checking what
/// a hand-edited file could get wrong.
pub fn read_distribution(path: &std::path::Path, scene: &sim_twin::Scene) -> Result<CollectionDistribution> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let d: CollectionDistribution = serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
    if !(0.0..=1.0).contains(&d.alpha) {
        bail!("{}: alpha {} is invalid, expected a weight in [0, 1]", path.display(), d.alpha);
    }
    for (task, regions) in &d.hard {
        if !scene.spec.tasks.iter().any(|t| &t.id == task) {
            bail!("{}: task {task} is not of scene {}", path.display(), scene.spec.name);
        }
        for r in regions {
            let group = scene.spec.reset_groups.iter().find(|g| g.name == r.group);
            let Some(g) = group else {
                bail!("{}: {task}'s reset group {} is not of scene {}", path.display(), r.group, scene.spec.name);
            };
            let inside = |v: [f64; 2], full: [f64; 2]| v[0] <= v[1] && v[0] >= full[0] - 1e-9 && v[1] <= full[1] + 1e-9;
            let weighted_part = r.weight.is_finite()
                && r.weight >= 0.0
                && inside(r.range.x, g.x)
                && inside(r.range.y, g.y)
                && inside(r.range.yaw, g.yaw);
            if !weighted_part {
                bail!(
                    "{}: a region of {task} ({}) is not a weighted part of its group's range",
                    path.display(),
                    r.group
                );
            }
        }
    }
    Ok(d)
}
