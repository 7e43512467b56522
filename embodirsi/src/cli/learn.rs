//! `embodirsi train` and `embodirsi serve-policy`.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use learner::model::BuiltinPolicy;
use learner::train::{TrainOptions, train as run_training};
use policy_bridge::Policy;

use super::{EnsembleFlag, emit, parse_ensemble};

#[derive(clap::Args, Debug)]
pub struct BenchLearnArgs {
    /// Scene: s1, s2, s3 or a scene TOML file.
    #[arg(long, default_value = "s3")]
    pub(crate) scene: String,
    /// Demonstrations per subtask of each checkpoint, ascending, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "50,200")]
    pub(crate) budgets: Vec<usize>,
    /// Evaluation episodes per subtask (the paper's N).
    #[arg(long, default_value_t = 50)]
    pub(crate) eval_episodes: u32,
    /// Folder for the demonstrations, checkpoints and reports (reused on rerun).
    #[arg(long, default_value = "target/bench-learn")]
    pub(crate) out: PathBuf,
    /// Camera image side of collection and evaluation, px.
    #[arg(long, default_value_t = 96)]
    pub(crate) collect_image_size: usize,
    /// Evaluation episode limit, simulated s.
    #[arg(long, default_value_t = 20.0)]
    pub(crate) max_seconds: f64,
    /// Policy steps (50 Hz) executed from each chunk before the next request, at most the
    /// chunk's length (50: whole chunks; openpi's ALOHA runtime replans every 25 of 50).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub(crate) replan_steps: u64,
    /// Temporal ensembling (ACT) of the replies, or `off`: each step's target is the mean
    /// of every reply's prediction for it, the older weighted exp(-M) per step more than
    /// the newer (ACT: 0.01).
    #[arg(long, value_name = "M|off", default_value = "0.01", value_parser = parse_ensemble)]
    pub(crate) temporal_ensemble: EnsembleFlag,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// Fine-tune each budget after the first from the previous budget's checkpoint for
    /// this many epochs (into `ckpt-B-finetuned`) instead of training every budget from
    /// scratch for --epochs (default 10).
    #[arg(long, value_name = "EPOCHS")]
    pub(crate) finetune_later: Option<u32>,
    /// Collect DART-style perturbed demonstrations (`collect --perturb-rad`: a smooth
    /// detour of this standard deviation per joint on each reach, rad, the recorded
    /// actions the program's clean targets). 0: none. A folder collected with another
    /// value is refused (give another --out); nothing in it is removed.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) perturb_rad: f64,
    /// Training seed (initialisation, shuffles, shifts), when it should differ from
    /// --seed, which then seeds only the collection and the evaluation resets: a second
    /// training seed on the same demonstrations trains into ckpt-B-train-seed-S/ (and
    /// evaluates into eval-B-train-seed-S/) beside the first's.
    #[arg(long)]
    pub(crate) train_seed: Option<u64>,
    /// Also evaluate each checkpoint with the true object poses in place of its object
    /// head's (needs --object-head; into eval-B-oracle/): the upper-bound diagnostic,
    /// printed beside each budget's figures and never as them.
    #[arg(long)]
    pub(crate) oracle_objects: bool,
    #[command(flatten)]
    pub(crate) training: TrainingFlags,
}

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// LeRobot v3.0 dataset to train on (repeat for several: rounds accumulate).
    #[arg(long = "dataset", required = true)]
    pub(crate) datasets: Vec<PathBuf>,
    /// Checkpoint folder to write (must not hold one unless --resume).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Continue the checkpoint in --out where it stopped, with its datasets and settings (a
    /// flag asking for another setting is named and refused, not ignored).
    #[arg(long)]
    pub(crate) resume: bool,
    /// Train at most this many epochs now and stop; a later --resume continues the same
    /// learning-rate schedule (time-boxed training on a laptop).
    #[arg(long)]
    pub(crate) stop_after: Option<u32>,
    /// Start from this checkpoint's weights, vocabulary and normalisation (the previous
    /// round's, as the paper's rounds do); the optimizer starts fresh.
    #[arg(long)]
    pub(crate) init: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) training: TrainingFlags,
    /// Threads reading the datasets (default: all cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Train on only the first this many successful episodes of each task (a budget over
    /// every --dataset, taken in the order given: the earlier rounds fill it first).
    #[arg(long)]
    pub(crate) per_task: Option<usize>,
    /// Train the task-conditioned value model V(o, l) instead of the policy: on every
    /// episode, failed ones too, to RECAP's target (negative steps to success over
    /// --value-horizon, clamped at -1; -1 throughout a failure).
    #[arg(long)]
    pub(crate) value: bool,
    /// Steps to success that map to value -1 (value model).
    #[arg(long, default_value_t = 1000)]
    pub(crate) value_horizon: usize,
    /// Arm model (piper or vx300s) whose forward kinematics gives --object-head the
    /// tools' positions.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
}

/// Image encoders of the built-in policy (`--encoder`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraEncoder {
    /// One encoder over all cameras stacked along the channels.
    Stacked,
    /// One encoder per camera, keypoints in its own image.
    PerCamera,
}

/// How the built-in policy trains (shared by `train` and `bench learn`).
#[derive(clap::Args, Debug, Clone)]
pub struct TrainingFlags {
    /// Epochs in all (a resumed run trains the missing ones); default 20, for `bench
    /// learn` 10, and for `rsi` and `bench rsi` 6 for R0 (later rounds: --finetune-epochs).
    #[arg(long)]
    pub(crate) epochs: Option<u32>,
    /// Samples per Adam update.
    #[arg(long, default_value_t = 64)]
    pub(crate) batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub(crate) lr: f64,
    /// Seed of the initialisation and the shuffles.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Side of the square network input, px (camera images are box-filtered to it).
    #[arg(long, default_value_t = 48)]
    pub(crate) image_size: usize,
    /// Cameras stacked into the input, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "cam_high,cam_left_wrist,cam_right_wrist")]
    pub(crate) cameras: Vec<String>,
    /// Keypoints (feature maps of the spatial soft-argmax), per encoder.
    #[arg(long, default_value_t = 32)]
    pub(crate) keypoints: usize,
    /// How the cameras reach the keypoints: `stacked` (one encoder over the cameras
    /// stacked along the channels, whose keypoints mix the views) or `per-camera` (an
    /// encoder and --keypoints keypoints in each camera's own image, as robomimic).
    #[arg(long, value_enum, default_value_t = CameraEncoder::Stacked)]
    pub(crate) encoder: CameraEncoder,
    /// Factor on the keypoint coordinates before the head (an object's keypoint moves
    /// about 0.02 of the image's [-1, 1] per cm at 48 px; the joint state is standardised).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) keypoint_gain: f32,
    /// Width of the MLP head.
    #[arg(long, default_value_t = 256)]
    pub(crate) hidden: usize,
    /// Action steps per predicted chunk (50 Hz).
    #[arg(long, default_value_t = 50)]
    pub(crate) horizon: usize,
    /// Take a training sample every this many frames.
    #[arg(long, default_value_t = 4)]
    pub(crate) stride: usize,
    /// Shift each training image by up to this many px per camera, edges replicated
    /// (random-shift augmentation, as DrQ / robomimic; 0: none). Inference never shifts.
    #[arg(long, default_value_t = 3)]
    pub(crate) shift_px: usize,
    /// Which cameras --shift-px moves: `all`, or `wrist` (only the cameras on a hand,
    /// keeping a fixed camera's absolute pixels, which say where objects are).
    #[arg(long, value_enum, default_value_t = learner::augment::ShiftCameras::All)]
    pub(crate) shift_cameras: learner::augment::ShiftCameras,
    /// Gaussian noise on the arm joints of every training state, in standard deviations of
    /// each joint over the data (0: none; grippers never; inference never adds it), against
    /// copying the demonstrations' paths from the state.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) state_noise: f32,
    /// Factor on the two grippers' terms of the policy's L1 action loss (1: every joint
    /// alike, as older checkpoints trained). A gripper shut half a second early costs the
    /// loss little and the episode everything.
    #[arg(long, default_value_t = 5.0)]
    pub(crate) gripper_weight: f32,
    /// Give the policy the time since the episode started as an input, as older
    /// checkpoints had (value models always have it).
    #[arg(long)]
    pub(crate) time_input: bool,
    /// Learning-rate schedule over the epochs: `cosine` (down to 5 % of --lr at the last
    /// update) or `constant`.
    #[arg(long, value_enum, default_value_t = learner::augment::LrSchedule::Cosine)]
    pub(crate) lr_schedule: learner::augment::LrSchedule,
    /// Predict each arm joint's target relative to the joint state the policy is asked
    /// in (openpi's delta actions for ALOHA; the grippers stay absolute) instead of the
    /// absolute joint targets ACT predicts. A fine-tune keeps its start's choice.
    #[arg(long)]
    pub(crate) delta_actions: bool,
    /// The object bottleneck: an object head predicts the task's source and target poses
    /// from the keypoints (trained on the privileged poses twin datasets carry; masked
    /// where a dataset has none), and the action head acts on that prediction, the tools'
    /// positions from the forward kinematics, the state, the task and the advantage flag.
    #[arg(long)]
    pub(crate) object_head: bool,
    /// With --object-head, keep the raw keypoints out of the action head: all it knows of
    /// the images is then the predicted object poses.
    #[arg(long, requires = "object_head")]
    pub(crate) no_head_keypoints: bool,
    /// With --object-head, the action head reads N keypoints of its own (a second
    /// soft-argmax set over the encoder's features, which the object loss never reaches)
    /// in place of the object head's: the object loss then shapes the keypoints that
    /// place the objects, and the action loss alone the ones the actions read (0: none).
    #[arg(long, value_name = "N", default_value_t = 0, requires = "object_head", conflicts_with = "no_head_keypoints")]
    pub(crate) action_keypoints: usize,
    /// Factor on the object head's loss (squared error on the normalised poses) added to
    /// the action loss.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) object_weight: f32,
    /// With --object-head, train the action head on the true object poses where a
    /// dataset has them (the object head still learns to predict them, and the policy
    /// always acts on its predictions): it learns to act on poses while the object head
    /// learns to see them ("learning by cheating").
    #[arg(long, requires = "object_head")]
    pub(crate) teacher_poses: bool,
    /// Gaussian noise on the teacher poses, in standard deviations of each value's
    /// per-task spread, so that the action head tolerates the object head's errors.
    #[arg(long, default_value_t = 0.0, requires = "teacher_poses")]
    pub(crate) pose_noise: f32,
    /// With --object-head, the first N epochs train the image encoder and the object head
    /// on the object loss alone (the action head still learns, reading them without
    /// passing its gradient back), so that the keypoints settle on the objects first.
    #[arg(long, value_name = "N", default_value_t = 0, requires = "object_head")]
    pub(crate) object_encoder_epochs: u32,
    /// With --object-head, the object loss covers every task's objects on every frame,
    /// not only the frame's own task's (the head is asked once per task): in one task's
    /// demonstration the other tasks' objects lie where their resets put them whatever
    /// the arm does, so the head learns to place each object from its image rather than
    /// from a hand that ends on it.
    #[arg(long, requires = "object_head")]
    pub(crate) every_task_labels: bool,
}

impl TrainingFlags {
    /// The flags as `embodirsi train` arguments, all but --epochs, --seed and
    /// --image-size (a workflow's own fields): what a client of the supervisor passes
    /// its `train` skill.
    pub(crate) fn train_args(&self) -> Vec<String> {
        fn name<E: clap::ValueEnum>(e: &E) -> String {
            e.to_possible_value().map(|v| v.get_name().to_string()).unwrap_or_default()
        }
        let mut args: Vec<String> = [
            ("--batch", self.batch.to_string()),
            ("--lr", self.lr.to_string()),
            ("--cameras", self.cameras.join(",")),
            ("--keypoints", self.keypoints.to_string()),
            ("--encoder", name(&self.encoder)),
            ("--keypoint-gain", self.keypoint_gain.to_string()),
            ("--hidden", self.hidden.to_string()),
            ("--horizon", self.horizon.to_string()),
            ("--stride", self.stride.to_string()),
            ("--shift-px", self.shift_px.to_string()),
            ("--shift-cameras", name(&self.shift_cameras)),
            ("--state-noise", self.state_noise.to_string()),
            ("--gripper-weight", self.gripper_weight.to_string()),
            ("--lr-schedule", name(&self.lr_schedule)),
            ("--object-weight", self.object_weight.to_string()),
        ]
        .into_iter()
        .flat_map(|(flag, value)| [flag.to_string(), value])
        .collect();
        let switches = [
            ("--time-input", self.time_input),
            ("--delta-actions", self.delta_actions),
            ("--object-head", self.object_head),
            ("--no-head-keypoints", self.no_head_keypoints),
            ("--teacher-poses", self.teacher_poses),
            ("--every-task-labels", self.every_task_labels),
        ];
        args.extend(switches.into_iter().filter(|(_, on)| *on).map(|(flag, _)| flag.to_string()));
        // These require their switch, so they go only with it.
        if self.teacher_poses {
            args.extend(["--pose-noise".to_string(), self.pose_noise.to_string()]);
        }
        if self.object_head {
            args.extend(["--object-encoder-epochs".to_string(), self.object_encoder_epochs.to_string()]);
            args.extend(["--action-keypoints".to_string(), self.action_keypoints.to_string()]);
        }
        args
    }
}

#[derive(clap::Args, Debug)]
pub struct AnnotateArgs {
    /// Dataset to label (left unchanged).
    #[arg(long)]
    pub(crate) dataset: PathBuf,
    /// Value checkpoint (`embodirsi train --value`).
    #[arg(long)]
    pub(crate) value: PathBuf,
    /// The annotated copy to write.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Look-ahead n of eq. td_advantage, steps (paper: 50).
    #[arg(long, default_value_t = 50)]
    pub(crate) lookahead: usize,
    /// delta per task as this quantile of the task's advantages (0.7: top 30 % positive).
    #[arg(long, default_value_t = 0.7, conflicts_with = "delta")]
    pub(crate) quantile: f64,
    /// A fixed delta for every task instead of a quantile.
    #[arg(long)]
    pub(crate) delta: Option<f64>,
    /// Label with the value model alone; by default a correction's or an operator's frames
    /// are positive and the policy's frames right before them negative (RECAP's rule).
    #[arg(long)]
    pub(crate) value_labels_only: bool,
}

#[derive(clap::Args, Debug)]
pub struct ServePolicyArgs {
    /// Checkpoint folder written by `embodirsi train`.
    #[arg(long)]
    pub(crate) ckpt: PathBuf,
    /// `ipc` (iceoryx2 shared memory, the loop's default) or `websocket` (openpi).
    #[arg(long, default_value = "ipc")]
    pub(crate) transport: String,
    /// Shared-memory service name (ipc): the loop connects with `--policy shm:NAME`.
    #[arg(long, default_value = "embodirsi")]
    pub(crate) name: String,
    /// Address to listen on (websocket): clients connect to `ws://ADDR`.
    #[arg(long, default_value = "127.0.0.1:8000")]
    pub(crate) addr: String,
    /// A file holding the API key that clients must send (`Authorization: Api-Key`),
    /// only its owner may read it (default: the EMBODIRSI_API_KEY environment variable;
    /// no key: none required).
    #[arg(long, value_name = "FILE")]
    pub(crate) api_key_file: Option<PathBuf>,
}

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
    if !(8..=256).contains(&args.image_size) || !args.image_size.is_multiple_of(learner::network::PATCH) {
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
    if !(args.pose_noise.is_finite() && args.pose_noise >= 0.0) {
        bail!("--pose-noise: {} is invalid, expected 0 or more standard deviations", args.pose_noise);
    }
    if !(args.object_weight.is_finite() && args.object_weight >= 0.0) {
        bail!("--object-weight: {} is invalid, expected a factor of 0 or more", args.object_weight);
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
        per_camera: args.encoder == CameraEncoder::PerCamera,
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
        object_head: args.object_head,
        head_keypoints: !args.no_head_keypoints,
        action_keypoints: args.action_keypoints,
        object_weight: args.object_weight,
        arm: "piper".into(),
        teacher_poses: args.teacher_poses,
        pose_noise: args.pose_noise,
        object_encoder_epochs: args.object_encoder_epochs,
        every_task_labels: args.every_task_labels,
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
        arm: sim_twin::ArmKind::from_name(&args.arm).context("--arm")?.name().to_string(),
        ..training_options(&args.training, super::threads(args.threads)?, 20)?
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
            let server = {
                let key = policy_bridge::openpi::api_key(args.api_key_file.as_deref()).context("--api-key-file")?;
                policy_bridge::openpi::OpenpiServer::bind(&args.addr, key).context("--addr")?
            };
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
    let threads = super::threads(args.threads)?;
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
            arm: args.arm.clone(),
            ..training_options(&args.training, threads, 10)?
        },
        finetune_later: args.finetune_later,
        max_seconds: args.max_seconds,
        replan_steps: Some(args.replan_steps),
        temporal_ensemble: args.temporal_ensemble.0,
        perturb_rad: args.perturb_rad,
        oracle_beside: args.oracle_objects,
    };
    if args.oracle_objects && !args.training.object_head {
        bail!("--oracle-objects evaluates checkpoints with an object head: pass --object-head too");
    }
    let r = rsi::bench::learn::run(&scene, &bench)?;
    let tasks: Vec<String> =
        r.budgets.first().map(|b| b.success_percent.iter().map(|t| t.0.clone()).collect()).unwrap_or_default();
    let collection = if r.collection.perturb_rad > 0.0 {
        format!("demonstrations perturbed by {} rad", r.collection.perturb_rad)
    } else {
        "unperturbed demonstrations".to_string()
    };
    let mut table = format!(
        "built-in policy on {} ({collection} {}, collection and evaluation seed {}, training seed {}, {} evaluation episodes per subtask)\n",
        r.scene, r.demos_digest, bench.seed, bench.train.seed, args.eval_episodes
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
        if let (Some(tasks), Some(mean)) = (&b.oracle_success_percent, b.oracle_scene_mean_percent) {
            table += &format!("{:>43}", "oracle (true poses, not a result)");
            for (_, p) in tasks {
                table += &format!("{:>7.1}%", record::evaluation::round_half_up(*p, 1));
            }
            table += &format!("{:>8.1}\n", record::evaluation::round_half_up(mean, 1));
        }
    }
    emit(table.trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}
