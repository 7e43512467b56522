//! `embodirsi eval`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use learner::model::BuiltinPolicy;
use rsi::eval::oracle::OracleObjects;
use rsi::eval::rollout::{ChunkSource, InProcess, RolloutOptions};
use rsi::eval::{EvalOptions, MakePolicy, evaluate};

use super::{EnsembleFlag, check_seconds, emit, parse_ensemble};

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Scene id (s1, s2, s3) or a scene TOML file.
    #[arg(long)]
    pub(crate) scene: String,
    /// The policy: a built-in checkpoint folder, `ws://HOST:PORT` (an openpi policy
    /// server, e.g. a pi0.5 one) or `shm:NAME` (a shared-memory policy service).
    #[arg(long)]
    pub(crate) policy: String,
    /// Subtasks to evaluate, comma separated (default: all of the scene's).
    #[arg(long, value_delimiter = ',')]
    pub(crate) task: Vec<String>,
    /// Episodes per subtask.
    #[arg(long, default_value_t = 50)]
    pub(crate) episodes: u32,
    /// Seed of the evaluation resets (their stream never meets collection's).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Folder for report.json and report.md.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// The station file of a lab's own layout (arm model, mounts, table, home pose,
    /// joint limits; `sim_twin::station::file` documents it), instead of the default
    /// Cobot Magic layout of --arm.
    #[arg(long, value_name = "FILE", conflicts_with = "arm")]
    pub(crate) station: Option<PathBuf>,
    /// Give up on an episode after this many simulated seconds.
    #[arg(long, default_value_t = 20.0)]
    pub(crate) max_seconds: f64,
    /// Camera image side, px.
    #[arg(long, default_value_t = 224)]
    pub(crate) image_size: usize,
    /// Policy steps (50 Hz) executed from each chunk before the next request, at most the
    /// chunk's length (default: 10 for a built-in checkpoint, with --temporal-ensemble;
    /// the whole chunk for a remote policy; openpi's ALOHA runtime replans every 25 of 50).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub(crate) replan_steps: Option<u64>,
    /// Temporal ensembling (ACT) of the replies, or `off`: each step's target is the mean
    /// of every reply's prediction for it, the older weighted exp(-M) per step more than
    /// the newer (ACT: 0.01). Default: 0.01 for a built-in checkpoint, off for a remote
    /// policy (it is not openpi's runtime).
    #[arg(long, value_name = "M|off", value_parser = parse_ensemble)]
    pub(crate) temporal_ensemble: Option<EnsembleFlag>,
    /// 50 Hz steps between an observation and its reply reaching the control loop (the
    /// loop starts a reply at the step it arrives): the robot's round trip, to compare an
    /// evaluation in the twin with one through the robot process. 0: lockstep.
    #[arg(long, default_value_t = 0)]
    pub(crate) latency_steps: u64,
    /// Parallel episodes (built-in checkpoints; a remote policy is asked one at a time).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Upper-bound diagnostic, never a policy result: a built-in checkpoint with an
    /// object head (`train --object-head`) acts on the task's true object poses from the
    /// twin instead of its own predicted ones. The report names the run as the oracle.
    #[arg(long)]
    pub(crate) oracle_objects: bool,
    /// Run one shard of the evaluation: every --num-shards-th trial of the task-major
    /// trial list, from this index (each trial keeps its number and reset seed). Default
    /// with --num-shards: SLURM_ARRAY_TASK_ID, or a Kubernetes Indexed Job's
    /// JOB_COMPLETION_INDEX. `embodirsi report merge-shards` joins the shards' reports.
    #[arg(long, requires = "num_shards")]
    pub(crate) shard_index: Option<u32>,
    /// Shards the evaluation is split into.
    #[arg(long)]
    pub(crate) num_shards: Option<u32>,
    /// A file holding the API key for an openpi server (`Authorization: Api-Key`), only
    /// its owner may read it (default: the EMBODIRSI_API_KEY environment variable).
    #[arg(long, value_name = "FILE")]
    pub(crate) api_key_file: Option<PathBuf>,
    /// Append " Advantage: positive" to the prompt, for a VLA trained on `dataset export`'s
    /// text-conditioned instructions (our own policies read the advantage flag that every
    /// observation carries; a stock openpi server sees only the prompt).
    #[arg(long)]
    pub(crate) advantage_text: bool,
    #[command(flatten)]
    pub(crate) watch: super::WatchFlags,
}

/// Steps a built-in checkpoint executes per request unless `--replan-steps` says
/// otherwise (with temporal ensembling; `bench learn` asks as often).
const BUILTIN_REPLAN_STEPS: u64 = 10;

/// The replanning interval and the temporal ensembling a policy gets unless
/// `--replan-steps` / `--temporal-ensemble` say otherwise: a built-in checkpoint does best
/// asked every 10 steps and ensembled (docs/results/learner.md); a remote policy gets its
/// chunks as they come.
pub(crate) fn pacing(builtin: bool, replan: Option<u64>, ensemble: Option<EnsembleFlag>) -> (Option<u64>, Option<f64>) {
    let replan = replan.or(builtin.then_some(BUILTIN_REPLAN_STEPS));
    let ensemble = match ensemble {
        Some(flag) => flag.0,
        None => builtin.then_some(rsi::eval::ensemble::ACT_DECAY_PER_STEP),
    };
    (replan, ensemble)
}

/// A policy spec as `--policy` takes it: a checkpoint folder, `ws://...` or `shm:...`.
pub fn policy_factory(spec: &str, api_key: Option<String>) -> Result<(Box<MakePolicy<'static>>, bool)> {
    if spec.starts_with("ws://") || spec.starts_with("shm:") {
        let spec = spec.to_string();
        let f = move || -> Result<Box<dyn ChunkSource>> {
            let t = policy_bridge::runner::connect(&spec, api_key.as_deref(), std::time::Duration::from_secs(30))
                .with_context(|| format!("--policy {spec}"))?;
            Ok(Box::new(t))
        };
        return Ok((Box::new(f), false));
    }
    let dir = Path::new(spec).to_path_buf();
    // Load once here so that a bad checkpoint fails before any episode runs.
    BuiltinPolicy::load(&dir).with_context(|| format!("--policy {spec}"))?;
    let f = move || -> Result<Box<dyn ChunkSource>> { Ok(Box::new(InProcess(BuiltinPolicy::load(&dir)?))) };
    Ok((Box::new(f), true))
}

/// The upper-bound diagnostic's workers: `spec` must be a built-in checkpoint with an
/// object head.
fn oracle_factory(spec: &str) -> Result<(Box<MakePolicy<'static>>, bool)> {
    if spec.starts_with("ws://") || spec.starts_with("shm:") {
        bail!("--oracle-objects takes a built-in checkpoint folder, not {spec}");
    }
    let dir = Path::new(spec).to_path_buf();
    OracleObjects::load(&dir).with_context(|| format!("--policy {spec}"))?;
    let f = move || -> Result<Box<dyn ChunkSource>> { Ok(Box::new(OracleObjects::load(&dir)?)) };
    Ok((Box::new(f), true))
}

pub fn eval(args: &EvalArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let station = super::station(args.station.as_deref(), &args.arm)?;
    check_seconds("--max-seconds", args.max_seconds)?;
    if args.episodes == 0 {
        bail!("--episodes: 0 is invalid, expected at least 1");
    }
    if !(16..=1024).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 16..=1024 px", args.image_size);
    }
    let key = policy_bridge::openpi::api_key(args.api_key_file.as_deref()).context("--api-key-file")?;
    let (factory, parallel) = match args.oracle_objects {
        true => oracle_factory(&args.policy)?,
        false => policy_factory(&args.policy, key)?,
    };
    let policy_name = match args.oracle_objects {
        true => format!("{} with {}", args.policy, rsi::eval::oracle::ORACLE_NAME),
        false => args.policy.clone(),
    };
    let threads = if parallel { super::threads(args.threads)? } else { 1 };
    let builtin = parallel;
    let watch = args.watch.watch(|| Ok(station.clone()))?;
    let (replan_steps, temporal_ensemble) = pacing(builtin, args.replan_steps, args.temporal_ensemble);
    let options = EvalOptions {
        watch,
        shard: super::shard(args.shard_index, args.num_shards)?,
        tasks: args.task.clone(),
        episodes: args.episodes,
        seed: args.seed,
        threads,
        rollout: RolloutOptions {
            max_seconds: args.max_seconds,
            image_size: args.image_size,
            advantage_text: args.advantage_text,
            latency_steps: args.latency_steps,
            replan_steps,
            temporal_ensemble,
        },
    };
    let n_tasks = if args.task.is_empty() { scene.spec.tasks.len() } else { args.task.len() };
    let jobs = n_tasks as u64 * u64::from(args.episodes);
    let mine = (0..jobs as usize).filter(|j| options.shard.is_none_or(|s| s.owns(*j))).count() as u64;
    let bar = batch::progress::bar(mine, "evaluating", "episodes");
    let successes = std::sync::atomic::AtomicU32::new(0);
    let on_trial = |t: &record::evaluation::Trial| {
        let s = successes.fetch_add(u32::from(t.success), std::sync::atomic::Ordering::Relaxed) + u32::from(t.success);
        bar.inc(1);
        bar.set_message(format!("{s} successes"));
    };
    let report = evaluate(&scene, &station, &policy_name, &options, factory.as_ref(), &on_trial)?;
    bar.finish_and_clear();
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    let table = record::evaluation::table(&report);
    std::fs::write(args.out.join("report.json"), serde_json::to_string_pretty(&report)?)?;
    let failures = record::evaluation::failure_table(&report);
    rsi::eval::write_views(&report, &scene, &args.out)?;
    emit(&table);
    if !failures.is_empty() {
        emit(failures.trim_end());
    }
    emit(&serde_json::to_string(&serde_json::json!({
        "scene": scene.spec.name,
        "policy": policy_name,
        "oracle_objects": args.oracle_objects,
        "episodes_per_task": args.episodes,
        "tasks": report.tasks.iter().map(|t| (t.task.clone(), t.success_percent)).collect::<std::collections::BTreeMap<_, _>>(),
        "scene_mean_percent": report.scenes.first().map(|s| s.mean_percent),
        "report": args.out.join("report.json"),
    }))?);
    Ok(true)
}
