//! `embodirsi eval`.

use std::path::Path;

use anyhow::{Context, Result, bail};
use learner::model::BuiltinPolicy;
use rsi::eval::rollout::{ChunkSource, InProcess, RolloutOptions};
use rsi::eval::{EvalOptions, MakePolicy, evaluate};

use super::{check_seconds, emit};
use crate::EvalArgs;

/// Steps a built-in checkpoint executes per request unless `--replan-steps` says
/// otherwise (with temporal ensembling; `bench learn` asks as often).
const BUILTIN_REPLAN_STEPS: u64 = 10;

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

pub fn eval(args: &EvalArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let station = sim_twin::Station::new(sim_twin::ArmKind::from_name(&args.arm).context("--arm")?)?;
    check_seconds("--max-seconds", args.max_seconds)?;
    if args.episodes == 0 {
        bail!("--episodes: 0 is invalid, expected at least 1");
    }
    if !(16..=1024).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 16..=1024 px", args.image_size);
    }
    let (factory, parallel) = policy_factory(&args.policy, args.api_key.clone())?;
    let threads = if parallel { super::bench::threads(args.threads)? } else { 1 };
    let builtin = parallel;
    let options = EvalOptions {
        tasks: args.task.clone(),
        episodes: args.episodes,
        seed: args.seed,
        threads,
        rollout: RolloutOptions {
            max_seconds: args.max_seconds,
            image_size: args.image_size,
            advantage_text: args.advantage_text,
            // A built-in checkpoint does best asked every 10 steps and ensembled (README,
            // "How it acts"); a remote policy gets its chunks as they come.
            replan_steps: args.replan_steps.or(builtin.then_some(BUILTIN_REPLAN_STEPS)),
            temporal_ensemble: match args.temporal_ensemble {
                Some(flag) => flag.0,
                None => builtin.then_some(rsi::eval::ensemble::ACT_DECAY_PER_STEP),
            },
        },
    };
    let n_tasks = if args.task.is_empty() { scene.spec.tasks.len() } else { args.task.len() };
    let bar = indicatif::ProgressBar::new((n_tasks as u32 * args.episodes) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("evaluating {bar:40} {pos}/{len} episodes {msg} [eta {eta}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let successes = std::sync::atomic::AtomicU32::new(0);
    let on_trial = |t: &record::evaluation::Trial| {
        let s = successes.fetch_add(u32::from(t.success), std::sync::atomic::Ordering::Relaxed) + u32::from(t.success);
        bar.inc(1);
        bar.set_message(format!("{s} successes"));
    };
    let report = evaluate(&scene, &station, &args.policy, &options, factory.as_ref(), &on_trial)?;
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
        "policy": args.policy,
        "episodes_per_task": args.episodes,
        "tasks": report.tasks.iter().map(|t| (t.task.clone(), t.success_percent)).collect::<std::collections::BTreeMap<_, _>>(),
        "scene_mean_percent": report.scenes.first().map(|s| s.mean_percent),
        "report": args.out.join("report.json"),
    }))?);
    Ok(true)
}
