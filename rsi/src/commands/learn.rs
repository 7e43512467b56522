//! `embodirsi train` and `embodirsi serve-policy`.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result, bail};
use policy_bridge::Policy;
use rsi::learner::model::BuiltinPolicy;
use rsi::learner::train::{TrainOptions, train as run_training};

use super::emit;
use crate::{ServePolicyArgs, TrainArgs};

pub fn train(args: &TrainArgs) -> Result<bool> {
    if args.epochs == 0 || args.batch == 0 || args.horizon == 0 || args.stride == 0 {
        bail!("--epochs, --batch, --horizon and --stride must be at least 1");
    }
    if !(8..=256).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 8..=256 px", args.image_size);
    }
    if !(args.lr.is_finite() && args.lr > 0.0) {
        bail!("--lr: {} is invalid, expected a positive learning rate", args.lr);
    }
    if args.cameras.is_empty() || args.keypoints == 0 || args.hidden == 0 {
        bail!("--cameras, --keypoints and --hidden must not be empty or zero");
    }
    let options = TrainOptions {
        datasets: args.datasets.clone(),
        out: args.out.clone(),
        init: args.init.clone(),
        resume: args.resume,
        epochs: args.epochs,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
        image_size: args.image_size,
        cameras: args.cameras.clone(),
        keypoints: args.keypoints,
        hidden: args.hidden,
        horizon: args.horizon,
        stride: args.stride,
        threads: super::bench::threads(args.threads)?,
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
            let server = policy_bridge::openpi::OpenpiServer::bind(&args.addr, args.api_key.clone()).context("--addr")?;
            emit(&format!("serving {} on ws://{} (tasks: {tasks})", args.ckpt.display(), server.local_addr()));
            let shared: Arc<Mutex<dyn Policy>> = Arc::new(Mutex::new(policy));
            server.serve(shared, stop);
        }
        other => bail!("--transport: {other:?} is invalid, expected ipc or websocket"),
    }
    Ok(true)
}
