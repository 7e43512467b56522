//! `embodirsi train` and `embodirsi serve-policy`.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result, bail};
use learner::model::BuiltinPolicy;
use learner::train::{TrainOptions, train as run_training};
use policy_bridge::Policy;

use super::emit;
use crate::{AnnotateArgs, BenchLearnArgs, ServePolicyArgs, TrainArgs, TrainingFlags};

/// Checks the training flags and fills the options they set (datasets, out, init and
/// resume are the caller's).
/// The flags as options; `default_epochs` where `--epochs` is not given.
pub(crate) fn training_options(args: &TrainingFlags, threads: usize, default_epochs: u32) -> Result<TrainOptions> {
    let epochs = args.epochs.unwrap_or(default_epochs);
    if epochs == 0 || args.batch == 0 || args.horizon == 0 || args.stride == 0 {
        bail!("--epochs, --batch, --horizon and --stride must be at least 1");
    }
    if args.horizon > control::MAX_CHUNK_LEN {
        bail!(
            "--horizon: {} steps is more than the control loop executes per chunk ({})",
            args.horizon,
            control::MAX_CHUNK_LEN
        );
    }
    if !(8..=256).contains(&args.image_size) || args.image_size % learner::network::PATCH != 0 {
        bail!("--image-size: {} is invalid, expected a multiple of 4 in 8..=256 px", args.image_size);
    }
    if !(args.lr.is_finite() && args.lr > 0.0) {
        bail!("--lr: {} is invalid, expected a positive learning rate", args.lr);
    }
    if args.cameras.is_empty() || args.keypoints == 0 || args.hidden == 0 {
        bail!("--cameras, --keypoints and --hidden must not be empty or zero");
    }
    if !(args.keypoint_gain.is_finite() && args.keypoint_gain > 0.0) {
        bail!("--keypoint-gain: {} is invalid, expected a positive factor", args.keypoint_gain);
    }
    if !(args.state_noise.is_finite() && args.state_noise >= 0.0) {
        bail!("--state-noise: {} is invalid, expected 0 or more standard deviations", args.state_noise);
    }
    if !(args.gripper_weight.is_finite() && args.gripper_weight > 0.0) {
        bail!("--gripper-weight: {} is invalid, expected a positive factor", args.gripper_weight);
    }
    if args.shift_px >= args.image_size / 2 {
        bail!(
            "--shift-px: {} px is invalid, expected less than half the image ({} px)",
            args.shift_px,
            args.image_size
        );
    }
    Ok(TrainOptions {
        datasets: Vec::new(),
        out: Default::default(),
        init: None,
        resume: false,
        epochs,
        stop_after: None,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        image_size: args.image_size,
        cameras: args.cameras.clone(),
        keypoints: args.keypoints,
        per_camera: args.encoder == crate::CameraEncoder::PerCamera,
        keypoint_gain: args.keypoint_gain,
        state_noise: args.state_noise,
        gripper_weight: args.gripper_weight,
        hidden: args.hidden,
        horizon: args.horizon,
        stride: args.stride,
        shift_px: args.shift_px,
        shift_cameras: args.shift_cameras,
        time_input: args.time_input,
        lr_schedule: args.lr_schedule,
        delta_actions: args.delta_actions,
        threads,
        per_task: None,
        kind: learner::checkpoint::ModelKind::Policy,
        value_horizon: 0,
    })
}

pub fn train(args: &TrainArgs) -> Result<bool> {
    if args.stop_after == Some(0) {
        bail!("--stop-after: 0 epochs is invalid, expected at least 1");
    }
    let options = TrainOptions {
        datasets: args.datasets.clone(),
        out: args.out.clone(),
        init: args.init.clone(),
        resume: args.resume,
        stop_after: args.stop_after,
        per_task: args.per_task,
        kind: if args.value { learner::checkpoint::ModelKind::Value } else { learner::checkpoint::ModelKind::Policy },
        value_horizon: args.value_horizon,
        ..training_options(&args.training, super::bench::threads(args.threads)?, 20)?
    };
    let r = run_training(&options)?;
    emit(&format!(
        "{} samples from {} episodes, {} tasks; {} epochs in the checkpoint ({} trained now, {:.1} s each); loss {} -> {}\ncheckpoint: {} (loss curve: loss.png)",
        r.samples,
        r.episodes,
        r.tasks,
        r.epochs,
        r.trained_epochs,
        r.seconds_per_epoch,
        r.first_loss.map_or("-".into(), |l| format!("{l:.4}")),
        r.last_loss.map_or("-".into(), |l| format!("{l:.4}")),
        r.checkpoint
    ));
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

pub fn annotate(args: &AnnotateArgs) -> Result<bool> {
    use learner::advantage::Threshold;
    if args.lookahead == 0 {
        bail!("--lookahead: 0 is invalid, expected at least 1 step");
    }
    let threshold = match args.delta {
        Some(d) if d.is_finite() => Threshold::Value(d),
        Some(d) => bail!("--delta: {d} is not a number"),
        None if (0.0..=1.0).contains(&args.quantile) => Threshold::Quantile(args.quantile),
        None => bail!("--quantile: {} is invalid, expected 0..=1", args.quantile),
    };
    let r = learner::annotate::annotate(&learner::annotate::AnnotateOptions {
        dataset: args.dataset.clone(),
        value: args.value.clone(),
        out: args.out.clone(),
        lookahead: args.lookahead,
        threshold,
        interventions: !args.value_labels_only,
    })?;
    let mut table = format!("{} episodes labelled into {}\n", r.episodes, r.out);
    table += &format!("{:<48}{:>8}{:>10}{:>10}\n", "task", "frames", "delta", "positive");
    for t in &r.tasks {
        table += &format!("{:<48}{:>8}{:>10.4}{:>9.1}%\n", t.task, t.frames, t.delta, 100.0 * t.positive_fraction);
    }
    emit(table.trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

pub fn serve_policy(args: &ServePolicyArgs) -> Result<bool> {
    let policy = BuiltinPolicy::load(&args.ckpt).with_context(|| format!("--ckpt {}", args.ckpt.display()))?;
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).context("installing the signal handler")?;
    }
    let tasks = policy.metadata()["tasks"].clone();
    match args.transport.as_str() {
        "ipc" => {
            let mut server = policy_bridge::shm::ShmServer::create(&args.name).context("--name")?;
            emit(&format!("serving {} over shared memory as shm:{} (tasks: {tasks})", args.ckpt.display(), args.name));
            let mut policy = policy;
            server.serve(&mut policy, &stop)?;
        }
        "websocket" => {
            let server =
                policy_bridge::openpi::OpenpiServer::bind(&args.addr, args.api_key.clone()).context("--addr")?;
            emit(&format!("serving {} on ws://{} (tasks: {tasks})", args.ckpt.display(), server.local_addr()));
            let shared: Arc<Mutex<dyn Policy>> = Arc::new(Mutex::new(policy));
            server.serve(shared, stop);
        }
        other => bail!("--transport: {other:?} is invalid, expected ipc or websocket"),
    }
    Ok(true)
}

pub fn bench_learn(args: &BenchLearnArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let arm = sim_twin::ArmKind::from_name(&args.arm).context("--arm")?;
    super::check_seconds("--max-seconds", args.max_seconds)?;
    if args.budgets.is_empty() || args.budgets.contains(&0) || args.eval_episodes == 0 || args.finetune_later == Some(0)
    {
        bail!("--budgets must be positive counts, --eval-episodes and --finetune-later at least 1");
    }
    if !(16..=1024).contains(&args.collect_image_size) {
        bail!("--collect-image-size: {} is invalid, expected 16..=1024 px", args.collect_image_size);
    }
    if !(args.perturb_rad.is_finite() && args.perturb_rad >= 0.0) {
        bail!("--perturb-rad: {} is invalid, expected a spread of 0 rad or more", args.perturb_rad);
    }
    let threads = super::bench::threads(args.threads)?;
    let bench = rsi::bench::learn::LearnBench {
        out: args.out.clone(),
        arm,
        budgets: args.budgets.clone(),
        eval_episodes: args.eval_episodes,
        seed: args.training.seed,
        threads,
        image_size: args.collect_image_size,
        train: TrainOptions {
            seed: args.train_seed.unwrap_or(args.training.seed),
            ..training_options(&args.training, threads, 10)?
        },
        finetune_later: args.finetune_later,
        max_seconds: args.max_seconds,
        replan_steps: Some(args.replan_steps),
        temporal_ensemble: args.temporal_ensemble.0,
        perturb_rad: args.perturb_rad,
    };
    let r = rsi::bench::learn::run(&scene, &bench)?;
    let tasks: Vec<String> =
        r.budgets.first().map(|b| b.success_percent.iter().map(|t| t.0.clone()).collect()).unwrap_or_default();
    let collection = if r.collection.perturb_rad > 0.0 {
        format!("demonstrations perturbed by {} rad", r.collection.perturb_rad)
    } else {
        "unperturbed demonstrations".to_string()
    };
    let mut table = format!(
        "built-in policy on {} ({collection}, collection and evaluation seed {}, training seed {}, {} evaluation episodes per subtask)\n",
        r.scene, bench.seed, bench.train.seed, args.eval_episodes
    );
    table += &format!("{:>8}{:>9}{:>7}{:>10}{:>9}", "demos", "samples", "epochs", "min/epoch", "CPU-min");
    for t in &tasks {
        table += &format!("{t:>8}");
    }
    table += &format!("{:>14}\n", "mean +- SD");
    for b in &r.budgets {
        table += &format!(
            "{:>8}{:>9}{:>7}{:>10.2}{:>9}",
            b.demos_per_task,
            b.samples,
            b.epochs,
            b.minutes_per_epoch,
            b.train_cpu_minutes.map_or_else(|| "-".into(), |m| format!("{m:.1}"))
        );
        for (_, p) in &b.success_percent {
            table += &format!("{:>7.1}%", record::evaluation::round_half_up(*p, 1));
        }
        table += &format!(
            "{:>8.1} +- {:.1}\n",
            record::evaluation::round_half_up(b.scene_mean_percent, 1),
            b.scene_sd_percent.map_or(0.0, |s| record::evaluation::round_half_up(s, 1))
        );
    }
    emit(table.trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}
