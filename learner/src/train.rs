//! `embodirsi train`: behaviour cloning of action chunks (L1 on normalized joint
//! targets, as ACT), seeded, checkpointed after every epoch, resumable, and able to
//! start from a previous round's checkpoint as the paper's rounds do.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use candle_core::Tensor;
use control::joint::GRIPPERS;
use serde::Serialize;

use super::augment::{LrSchedule, ShiftCameras, camera_shifts, shift_cameras, state_noise};
use super::checkpoint::{
    CheckpointPaths, EpochRecord, FORMAT, ModelKind, Normalizer, PolicyConfig, ROBOT_DOF, VERSION,
};
use super::model::{Model, SampleInput};
use super::network::{ActionGradient, GivenObjects, NetShape};
use super::optim::{Adam, SplitMix};
use super::samples::{self, SampleOptions, Samples};

/// What to train.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Datasets (LeRobot v3.0), read in order and trained on together.
    pub datasets: Vec<PathBuf>,
    /// Checkpoint folder to write.
    pub out: PathBuf,
    /// Start from this checkpoint's weights (the previous round's).
    pub init: Option<PathBuf>,
    /// Continue the checkpoint in `out` where it stopped.
    pub resume: bool,
    /// Epochs in all (a resumed run trains the ones missing).
    pub epochs: u32,
    /// Train at most this many epochs in this run and stop (a later `resume` continues
    /// the same learning-rate schedule, bit for bit).
    pub stop_after: Option<u32>,
    /// Samples per update.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Seed of the initialisation and the shuffles.
    pub seed: u64,
    /// Network and input sizes (tasks are the datasets' or `init`'s).
    pub image_size: usize,
    /// Cameras stacked into the input.
    pub cameras: Vec<String>,
    /// Keypoints of the spatial soft-argmax (per camera with `per_camera`).
    pub keypoints: usize,
    /// One encoder per camera instead of one over the stacked cameras.
    pub per_camera: bool,
    /// Factor on the keypoint coordinates before the head ([`NetShape::keypoint_gain`]).
    pub keypoint_gain: f32,
    /// Width of the MLP head.
    pub hidden: usize,
    /// Action steps per chunk.
    pub horizon: usize,
    /// A sample every `stride` frames.
    pub stride: usize,
    /// Give a policy the time since the episode started as an input (value models
    /// always have it).
    pub time_input: bool,
    /// Random shift of training images, px per camera (0: none).
    pub shift_px: usize,
    /// Which cameras the shift moves.
    pub shift_cameras: ShiftCameras,
    /// Gaussian noise on the arm joints of training states, in standard deviations (0:
    /// none).
    pub state_noise: f32,
    /// Factor on the two grippers' terms of a policy's L1 loss (1: every joint alike).
    /// A gripper that shuts half a second early costs the loss a few frames of one of 14
    /// dimensions, but the episode: the arm then carries nothing.
    pub gripper_weight: f32,
    /// Learning-rate schedule over the epochs.
    pub lr_schedule: LrSchedule,
    /// A policy predicts arm-joint targets relative to the joint state it is asked in
    /// ([`PolicyConfig::delta_actions`]).
    pub delta_actions: bool,
    /// Threads for reading datasets.
    pub threads: usize,
    /// Train on only the first this many successful episodes of each task, counted over
    /// the datasets in order.
    pub per_task: Option<usize>,
    /// A policy (action chunks from successful episodes) or a value model (all episodes).
    pub kind: ModelKind,
    /// Value models: steps to success that map to value -1.
    pub value_horizon: usize,
    /// The object bottleneck ([`NetShape::object_head`]): predict the task's object
    /// poses from the keypoints, then act on them and the tools' positions.
    pub object_head: bool,
    /// With the object head, the raw keypoints reach the action head too.
    pub head_keypoints: bool,
    /// With the object head, the action head's own keypoints per encoder, in place of
    /// the object head's ([`NetShape::action_keypoints`]; 0: none).
    pub action_keypoints: usize,
    /// Factor on the object head's loss ([`PolicyConfig::object_weight`]).
    pub object_weight: f32,
    /// Arm model of the tools' forward kinematics (`piper`, `vx300s`).
    pub arm: String,
    /// With the object head, train the action head on the true poses
    /// ([`PolicyConfig::teacher_poses`]).
    pub teacher_poses: bool,
    /// Noise on the teacher poses ([`PolicyConfig::pose_noise`]).
    pub pose_noise: f32,
    /// With the object head, the first this many epochs train the image encoder on the
    /// object loss alone ([`PolicyConfig::object_encoder_epochs`]).
    pub object_encoder_epochs: u32,
    /// With the object head, its loss covers every task's objects on every frame
    /// ([`PolicyConfig::every_task_labels`]).
    pub every_task_labels: bool,
}

/// What a run did.
#[derive(Clone, Debug, Serialize)]
pub struct TrainReport {
    /// Checkpoint folder.
    pub checkpoint: String,
    /// Samples trained on.
    pub samples: usize,
    /// Episodes they come from.
    pub episodes: usize,
    /// Tasks of the vocabulary.
    pub tasks: usize,
    /// Epochs in the checkpoint now.
    pub epochs: u32,
    /// Epochs this run trained.
    pub trained_epochs: u32,
    /// Loss of the first and of the last epoch.
    pub first_loss: Option<f64>,
    /// Loss of the last epoch.
    pub last_loss: Option<f64>,
    /// Mean wall seconds per epoch this run.
    pub seconds_per_epoch: f64,
    /// Seconds reading the datasets.
    pub read_seconds: f64,
}

fn read_all(options: &TrainOptions, vocabulary: Option<&[String]>) -> Result<Samples> {
    let sample_options = SampleOptions {
        image_size: options.image_size,
        cameras: options.cameras.clone(),
        horizon: options.horizon,
        stride: options.stride,
        threads: options.threads,
        per_task: options.per_task,
        include_failures: options.kind == ModelKind::Value,
        value_horizon: options.value_horizon.max(1),
        every_task_labels: every_task_labels(options),
    };
    if options.datasets.is_empty() {
        bail!("give at least one --dataset");
    }
    // One vocabulary across datasets: the union, sorted, unless a checkpoint fixes it.
    let vocabulary: Vec<String> = match vocabulary {
        Some(v) => v.to_vec(),
        None => {
            let mut all = Vec::new();
            for d in &options.datasets {
                let ds = record::lerobot::Dataset::open(d).with_context(|| format!("dataset {}", d.display()))?;
                let keep = |e: &&record::lerobot::reader::EpisodeRow| {
                    options.kind == ModelKind::Value || e.meta.success != Some(false)
                };
                all.extend(ds.episodes.iter().filter(keep).flat_map(|e| e.tasks.clone()));
            }
            all.sort();
            all.dedup();
            all
        }
    };
    let mut all = Samples { tasks: vocabulary.clone(), ..Samples::default() };
    let mut kept = samples::PerTaskCount::new();
    for d in &options.datasets {
        all.append(samples::load(d, &sample_options, Some(&vocabulary), &mut kept)?);
    }
    if options.delta_actions && options.kind == ModelKind::Policy {
        all.make_actions_relative();
    }
    Ok(all)
}

fn save(model: &Model, adam: &Adam, paths: &CheckpointPaths) -> Result<()> {
    // Tensors first under temporary names, then renamed, then policy.json last: a
    // crash mid-save leaves the previous epoch's checkpoint whole.
    let (model_tmp, adam_tmp) = (paths.dir.join("model.safetensors.tmp"), paths.dir.join("optimizer.safetensors.tmp"));
    model.vars.save(&model_tmp).with_context(|| format!("{}", model_tmp.display()))?;
    adam.save(&adam_tmp).with_context(|| format!("{}", adam_tmp.display()))?;
    std::fs::rename(&model_tmp, paths.model())?;
    std::fs::rename(&adam_tmp, paths.optimizer())?;
    paths.write_config(&model.config)
}

/// The training settings in which `options` asks for something other than what the
/// checkpoint of `config` was trained with, one `--flag checkpoint's (asked: value)` entry
/// each. A resume continues the checkpoint's own training, so any entry here would be
/// silently ignored; the epochs, the datasets' readers and `--init` are not settings of
/// that kind (a resume may ask for more epochs; the datasets are checked on their own).
pub fn differing_settings(config: &PolicyConfig, options: &TrainOptions) -> Vec<String> {
    fn name<T: Serialize>(v: &T) -> String {
        serde_json::to_value(v).ok().and_then(|j| j.as_str().map(str::to_owned)).unwrap_or_default()
    }
    let encoder = |per_camera: bool| if per_camera { "per-camera" } else { "stacked" }.to_string();
    let kind = |k: ModelKind| if k == ModelKind::Value { "a value model" } else { "a policy" }.to_string();
    let value = options.kind == ModelKind::Value;
    let shape = &config.shape;
    let pairs = [
        ("--value:", kind(config.kind), kind(options.kind)),
        ("--seed", config.seed.to_string(), options.seed.to_string()),
        ("--lr", config.lr.to_string(), options.lr.to_string()),
        ("--batch", config.batch.to_string(), options.batch.to_string()),
        ("--stride", config.stride.to_string(), options.stride.to_string()),
        ("--shift-px", config.shift_px.to_string(), options.shift_px.to_string()),
        ("--shift-cameras", name(&config.shift_cameras), name(&options.shift_cameras)),
        ("--state-noise", config.state_noise.to_string(), options.state_noise.to_string()),
        (
            "--gripper-weight",
            config.gripper_weight.to_string(),
            if value { 1.0 } else { options.gripper_weight }.to_string(),
        ),
        ("--lr-schedule", name(&config.lr_schedule), name(&options.lr_schedule)),
        ("--delta-actions", config.delta_actions.to_string(), (options.delta_actions && !value).to_string()),
        ("--image-size", shape.image_size.to_string(), options.image_size.to_string()),
        ("--cameras", config.cameras.join(","), options.cameras.join(",")),
        ("--keypoints", shape.keypoints.to_string(), options.keypoints.to_string()),
        ("--encoder", encoder(shape.per_camera), encoder(options.per_camera)),
        ("--keypoint-gain", shape.keypoint_gain.to_string(), options.keypoint_gain.to_string()),
        ("--hidden", shape.hidden.to_string(), options.hidden.to_string()),
        ("--horizon", shape.horizon.to_string(), options.horizon.to_string()),
        ("--time-input", shape.time_input.to_string(), (options.time_input || value).to_string()),
        ("--object-head", shape.object_head.to_string(), options.object_head.to_string()),
        ("--head-keypoints", shape.head_keypoints.to_string(), options.head_keypoints.to_string()),
        ("--action-keypoints", shape.action_keypoints.to_string(), action_keypoints(options).to_string()),
        ("--object-weight", config.object_weight.to_string(), object_weight(options).to_string()),
        ("--arm", config.arm.clone(), options.arm.clone()),
        (
            "--teacher-poses",
            config.teacher_poses.to_string(),
            (options.teacher_poses && options.object_head).to_string(),
        ),
        ("--pose-noise", config.pose_noise.to_string(), teacher_noise(options).to_string()),
        (
            "--object-encoder-epochs",
            config.object_encoder_epochs.to_string(),
            object_encoder_epochs(options).to_string(),
        ),
        ("--every-task-labels", config.every_task_labels.to_string(), every_task_labels(options).to_string()),
    ];
    let mut out: Vec<String> = pairs
        .into_iter()
        .filter(|(_, had, asked)| had != asked)
        .map(|(flag, had, asked)| format!("{flag} {had} (asked: {asked})"))
        .collect();
    if value && config.value_horizon != options.value_horizon.max(1) {
        out.push(format!("--value-horizon {} (asked: {})", config.value_horizon, options.value_horizon.max(1)));
    }
    out
}

/// A checkpoint being trained: its model, its optimizer and the samples it trains on.
type Started = (Model, Adam, Samples);

/// Opens the checkpoint in `paths` to continue it: the same datasets and settings, or
/// an error naming what differs.
fn resume(options: &TrainOptions, paths: &CheckpointPaths) -> Result<Started> {
    let model = Model::load(&paths.dir)?;
    let wanted: Vec<String> = options.datasets.iter().map(|d| d.display().to_string()).collect();
    if model.config.datasets != wanted {
        bail!(
            "{} was trained on {:?}, not {:?}: resume with the same datasets",
            paths.dir.display(),
            model.config.datasets,
            wanted
        );
    }
    let differing = differing_settings(&model.config, options);
    if !differing.is_empty() {
        bail!(
            "{} was trained with other settings ({}): resume with the checkpoint's, or train into another --out",
            paths.dir.display(),
            differing.join("; ")
        );
    }
    let mut adam = Adam::new(&model.vars, model.config.lr)?;
    adam.load(&paths.optimizer()).with_context(|| format!("{}", paths.optimizer().display()))?;
    // Every setting that shapes the samples matched above, so `options` reads them as
    // the checkpoint was trained.
    let data = read_all(options, Some(&model.config.tasks))?;
    Ok((model, adam, data))
}

/// A fine-tune must keep what its start's head was fitted to: the time input, the
/// keypoint gain and absolute or delta actions.
fn check_init(init: &PolicyConfig, dir: &Path, options: &TrainOptions) -> Result<()> {
    let policy = options.kind == ModelKind::Policy;
    if policy && init.shape.time_input != options.time_input {
        let fix = if init.shape.time_input {
            "reads the time as an input: pass --time-input to fine-tune it"
        } else {
            "does not read the time: fine-tune it without --time-input"
        };
        bail!("{} {fix}", dir.display());
    }
    if init.shape.keypoint_gain != options.keypoint_gain {
        bail!(
            "{} was trained with --keypoint-gain {}: pass it to fine-tune it (its head is fitted to that scale)",
            dir.display(),
            init.shape.keypoint_gain
        );
    }
    if policy && init.delta_actions != options.delta_actions {
        let fix = if init.delta_actions { "pass --delta-actions" } else { "leave out --delta-actions" };
        bail!(
            "{} predicts {} actions: {fix} to fine-tune it",
            dir.display(),
            if init.delta_actions { "delta" } else { "absolute" }
        );
    }
    Ok(())
}

/// The configuration of a new checkpoint for `options` on `data`, from `init`'s
/// normalisation when it fine-tunes one.
fn new_config(options: &TrainOptions, data: &Samples, init: Option<&PolicyConfig>) -> Result<PolicyConfig> {
    let value = options.kind == ModelKind::Value;
    let shape = NetShape {
        image_size: options.image_size,
        cameras: options.cameras.len(),
        keypoints: options.keypoints,
        tasks: data.tasks.len(),
        action_dim: ROBOT_DOF,
        horizon: options.horizon,
        hidden: options.hidden,
        value_head: value,
        time_input: options.time_input || value,
        per_camera: options.per_camera,
        keypoint_gain: options.keypoint_gain,
        object_head: options.object_head,
        head_keypoints: options.head_keypoints || !options.object_head,
        action_keypoints: action_keypoints(options),
    };
    let (object_norm, tool_norm) = match (options.object_head, init) {
        (false, _) => (None, None),
        (true, Some(c)) => (c.object_norm.clone(), c.tool_norm.clone()),
        (true, None) => (Some(fit_labels(data)), Some(fit_tools(data, &options.arm)?)),
    };
    // A fine-tune keeps its start's normalisation: the weights were fitted to it.
    let (state_norm, action_norm) = match init {
        Some(c) => (c.state_norm.clone(), c.action_norm.clone()),
        None => (Normalizer::fit(&data.states, ROBOT_DOF, 1e-2), Normalizer::fit(&data.actions, ROBOT_DOF, 1e-2)),
    };
    Ok(PolicyConfig {
        format: FORMAT.into(),
        version: VERSION,
        kind: options.kind,
        value_horizon: if value { options.value_horizon.max(1) } else { 0 },
        shape,
        cameras: options.cameras.clone(),
        tasks: data.tasks.clone(),
        fps: 50,
        state_norm,
        action_norm,
        seed: options.seed,
        lr: options.lr,
        batch: options.batch,
        stride: options.stride,
        shift_px: options.shift_px,
        shift_cameras: options.shift_cameras,
        state_noise: options.state_noise,
        // A value model has no gripper terms to weigh.
        gripper_weight: if value { 1.0 } else { options.gripper_weight },
        lr_schedule: options.lr_schedule,
        object_norm,
        tool_norm,
        object_weight: object_weight(options),
        teacher_poses: options.teacher_poses && options.object_head,
        pose_noise: teacher_noise(options),
        object_encoder_epochs: object_encoder_epochs(options),
        every_task_labels: every_task_labels(options),
        arm: options.arm.clone(),
        delta_actions: options.delta_actions && !value,
        planned_epochs: options.epochs,
        datasets: options.datasets.iter().map(|d| d.display().to_string()).collect(),
        init: options.init.as_ref().map(|d| d.display().to_string()),
        history: Vec::new(),
    })
}

/// The teacher poses' noise a run asks for (none without teacher poses).
fn teacher_noise(options: &TrainOptions) -> f32 {
    if options.teacher_poses && options.object_head { options.pose_noise } else { 0.0 }
}

/// The action head's own keypoints a run asks for (none without the object head).
fn action_keypoints(options: &TrainOptions) -> usize {
    if options.object_head { options.action_keypoints } else { 0 }
}

/// The object-only encoder epochs a run asks for (none without the object head).
fn object_encoder_epochs(options: &TrainOptions) -> u32 {
    if options.object_head { options.object_encoder_epochs } else { 0 }
}

/// Whether a run's object loss covers every task's objects (never without the object head).
fn every_task_labels(options: &TrainOptions) -> bool {
    options.object_head && options.every_task_labels
}

/// The object loss's weight a run asks for (none without the object head).
fn object_weight(options: &TrainOptions) -> f32 {
    if options.object_head { options.object_weight } else { 0.0 }
}

/// Normalisation of the object labels, per task, over the samples that have them (each
/// value over the samples where it counts; with every task's labels, over all of that
/// task's rows); mean 0 and SD 1 where none does.
fn fit_labels(data: &Samples) -> Vec<Normalizer> {
    use super::objects::OBJECT_LABELS;
    let tasks = data.tasks.len();
    // (label row, weight row, task) of every row the object loss reads.
    let rows: Vec<(&[f32], &[f32], usize)> = match data.task_labels.is_empty() {
        true => data
            .object_labels
            .chunks_exact(OBJECT_LABELS)
            .zip(data.label_weights.chunks_exact(OBJECT_LABELS))
            .zip(&data.task)
            .map(|((l, w), t)| (l, w, usize::from(*t)))
            .collect(),
        false => data
            .task_labels
            .chunks_exact(OBJECT_LABELS)
            .zip(data.task_label_weights.chunks_exact(OBJECT_LABELS))
            .enumerate()
            .map(|(r, (l, w))| (l, w, r % tasks.max(1)))
            .collect(),
    };
    (0..tasks)
        .map(|task| {
            let mut mean = vec![0.0f32; OBJECT_LABELS];
            let mut std = vec![1.0f32; OBJECT_LABELS];
            for d in 0..OBJECT_LABELS {
                let values: Vec<f32> =
                    rows.iter().filter(|(_, w, t)| w[d] > 0.0 && *t == task).map(|(l, _, _)| l[d]).collect();
                if !values.is_empty() {
                    let n = Normalizer::fit(&values, 1, 1e-3);
                    (mean[d], std[d]) = (n.mean[0], n.std[0]);
                }
            }
            Normalizer { mean, std }
        })
        .collect()
}

/// Normalisation of the tools' positions over the training states.
fn fit_tools(data: &Samples, arm: &str) -> Result<Normalizer> {
    let kinematics = super::objects::ToolKinematics::new(sim_twin::ArmKind::from_name(arm)?)?;
    let tools: Vec<f32> = data.states.chunks_exact(ROBOT_DOF).flat_map(|s| kinematics.tools(s)).collect();
    Ok(Normalizer::fit(&tools, super::objects::TOOL_INPUTS, 1e-3))
}

/// A new checkpoint in `paths`, from scratch or from `options.init`'s weights.
fn start(options: &TrainOptions, paths: &CheckpointPaths) -> Result<Started> {
    let init = match &options.init {
        Some(dir) => {
            let c = CheckpointPaths { dir: dir.clone() }.read_config()?;
            check_init(&c, dir, options)?;
            Some(c)
        }
        None => None,
    };
    let data = read_all(options, init.as_ref().map(|c| c.tasks.as_slice()))?;
    if data.is_empty() {
        bail!("the datasets hold no frame to train on");
    }
    if options.object_head && data.label_weights.iter().all(|w| *w == 0.0) {
        tracing::warn!(
            "--object-head: no dataset holds object labels (twin datasets carry them), so the object head learns \
             from the action loss alone"
        );
    }
    let config = new_config(options, &data, init.as_ref())?;
    config.check(&paths.config())?;
    let mut model = Model::new(config)?;
    if let Some(dir) = &options.init {
        model.load_weights(dir)?;
    }
    std::fs::create_dir_all(&paths.dir).with_context(|| format!("{}", paths.dir.display()))?;
    let adam = Adam::new(&model.vars, options.lr)?;
    Ok((model, adam, data))
}

/// Trains (or resumes) and writes the checkpoint after every epoch.
pub fn train(options: &TrainOptions) -> Result<TrainReport> {
    let paths = CheckpointPaths { dir: options.out.clone() };
    let t_read = Instant::now();
    let exists = paths.config().exists();
    if exists && !options.resume {
        bail!("{} already holds a checkpoint: pass --resume to continue it, or another --out", paths.dir.display());
    }
    let (mut model, mut adam, data) = if exists { resume(options, &paths)? } else { start(options, &paths)? };
    let read_seconds = t_read.elapsed().as_secs_f64();
    let done = model.config.history.len() as u32;
    let mut trained = 0;
    let t_train = Instant::now();
    // The schedule spans the epochs planned when the checkpoint began; a resume asking
    // for more stretches the rest of it (epochs already trained keep their rates).
    model.config.planned_epochs = model.config.planned_epochs.max(options.epochs);
    let planned = model.config.planned_epochs;
    let last = options.stop_after.map_or(options.epochs, |n| options.epochs.min(done + n));
    for epoch in done + 1..=last {
        let record = run_epoch(&model, &mut adam, &data, epoch, planned)?;
        tracing::info!(epoch, loss = record.loss, seconds = record.seconds, "epoch");
        model.config.history.push(record);
        save(&model, &adam, &paths)?;
        super::plot::loss_curve(&model.config.history, &paths.loss_plot())?;
        trained += 1;
    }
    let history = &model.config.history;
    Ok(TrainReport {
        checkpoint: paths.dir.display().to_string(),
        samples: data.len(),
        episodes: data.episodes,
        tasks: data.tasks.len(),
        epochs: history.len() as u32,
        trained_epochs: trained,
        first_loss: history.first().map(|r| r.loss),
        last_loss: history.last().map(|r| r.loss),
        seconds_per_epoch: if trained > 0 { t_train.elapsed().as_secs_f64() / f64::from(trained) } else { 0.0 },
        read_seconds,
    })
}

/// The batch's object labels, normalised as the object head predicts them, and the
/// weight of each value ([`Samples::label_weights`]: 0 where a sample has no label and for
/// round objects' yaw), both [B, OBJECT_LABELS]: the object loss's target and the
/// teacher poses.
fn batch_labels(model: &Model, data: &Samples, batch: &[usize]) -> Result<(Tensor, Tensor)> {
    use super::objects::OBJECT_LABELS;
    let labels: Vec<[f32; OBJECT_LABELS]> =
        batch.iter().map(|&i| std::array::from_fn(|d| data.object_labels[i * OBJECT_LABELS + d])).collect();
    let tasks: Vec<usize> = batch.iter().map(|&i| usize::from(data.task[i])).collect();
    let weights: Vec<f32> = batch
        .iter()
        .flat_map(|&i| data.label_weights[i * OBJECT_LABELS..(i + 1) * OBJECT_LABELS].iter().copied())
        .collect();
    let weights = Tensor::from_vec(weights, (batch.len(), OBJECT_LABELS), model.device())?;
    Ok((model.object_tensor(&labels, &tasks)?, weights))
}

/// [`batch_labels`] for every task of the vocabulary at each sample of the batch
/// ([`Samples::task_labels`]), [B * T, OBJECT_LABELS] sample-major, as
/// [`super::network::Forward::every_task_objects`] predicts them.
fn batch_every_task_labels(model: &Model, data: &Samples, batch: &[usize]) -> Result<(Tensor, Tensor)> {
    use super::objects::OBJECT_LABELS;
    let tasks = data.tasks.len();
    let per_sample = tasks * OBJECT_LABELS;
    if data.task_labels.len() != data.len() * per_sample || data.task_label_weights.len() != data.task_labels.len() {
        bail!("the samples hold no label of every task (read them with every_task_labels)");
    }
    let rows = |v: &[f32]| -> Vec<f32> {
        batch.iter().flat_map(|&i| v[i * per_sample..(i + 1) * per_sample].iter().copied()).collect()
    };
    let (labels, weights) = (rows(&data.task_labels), rows(&data.task_label_weights));
    let labels: Vec<[f32; OBJECT_LABELS]> =
        labels.chunks_exact(OBJECT_LABELS).map(|l| std::array::from_fn(|d| l[d])).collect();
    let row_tasks: Vec<usize> = (0..batch.len() * tasks).map(|r| r % tasks).collect();
    let weights = Tensor::from_vec(weights, (batch.len() * tasks, OBJECT_LABELS), model.device())?;
    Ok((model.object_tensor(&labels, &row_tasks)?, weights))
}

/// The object head's loss on one batch: the squared error on the normalised labels,
/// weighted per value and averaged over the batch's values.
fn object_loss(predicted: &Tensor, (target, weights): &(Tensor, Tensor)) -> Result<Tensor> {
    Ok((predicted - target)?.sqr()?.mul(weights)?.mean_all()?)
}

/// The teacher poses the action head reads in place of the object head's: the batch's
/// true poses with the checkpoint's pose noise, where the label weights are 1.
fn teacher_poses(model: &Model, batch: &[usize], epoch: u32, (labels, _): &(Tensor, Tensor)) -> Result<Tensor> {
    let config = &model.config;
    if config.pose_noise <= 0.0 {
        return Ok(labels.clone());
    }
    let noise: Vec<f32> =
        batch.iter().flat_map(|&i| super::augment::pose_noise(config.seed, epoch, i, config.pose_noise)).collect();
    let rows = super::objects::OBJECT_LABELS;
    Ok((labels + Tensor::from_vec(noise, (batch.len(), rows), model.device())?)?)
}

/// One pass over the samples in a seeded order (images shifted and the rate scheduled
/// as the checkpoint says); returns its mean loss. `epochs`: how many epochs the
/// learning-rate schedule spans.
fn run_epoch(model: &Model, adam: &mut Adam, data: &Samples, epoch: u32, epochs: u32) -> Result<EpochRecord> {
    let (t0, cpu0) = (Instant::now(), control::cpu_time::cpu_seconds(libc::RUSAGE_SELF));
    let config = &model.config;
    let mut order: Vec<usize> = (0..data.len()).collect();
    SplitMix(config.seed ^ u64::from(epoch).wrapping_mul(0xA24B_AED4_963E_E407)).shuffle(&mut order);
    let chunk_len = config.shape.out_dim();
    let size = config.shape.image_size;
    let batch_size = config.batch.max(1);
    let per_epoch = data.len().div_ceil(batch_size);
    let updates = (per_epoch * epochs.max(1) as usize).max(2);
    let bar = batch::progress::bar(data.len() as u64, &format!("epoch {epoch}"), "samples");
    let (mut sum, mut batches) = (0.0, 0usize);
    let mut shifted = vec![0u8; batch_size * data.image_len];
    let mut noisy = vec![0f32; batch_size * ROBOT_DOF];
    // Per output weights of the L1 loss, only when the grippers weigh differently (the
    // unweighted loss stays the exact computation older checkpoints trained with).
    let loss_weights = (config.kind == ModelKind::Policy && config.gripper_weight != 1.0)
        .then(|| {
            let w: Vec<f32> = (0..chunk_len)
                .map(|k| if GRIPPERS.contains(&(k % ROBOT_DOF)) { config.gripper_weight } else { 1.0 })
                .collect();
            Tensor::from_vec(w, (1, chunk_len), model.device())
        })
        .transpose()?;
    for (b, batch) in order.chunks(batch_size).enumerate() {
        let update = (epoch.max(1) as usize - 1) * per_epoch + b;
        adam.lr = config.lr_schedule.rate(config.lr, update as f64 / (updates - 1) as f64);
        for (slot, &i) in batch.iter().enumerate() {
            let src = &data.images[i * data.image_len..(i + 1) * data.image_len];
            let dst = &mut shifted[slot * data.image_len..(slot + 1) * data.image_len];
            if config.shift_px == 0 {
                dst.copy_from_slice(src);
            } else {
                let shifts =
                    camera_shifts(config.seed, epoch, i, &config.cameras, config.shift_px, config.shift_cameras);
                shift_cameras(src, size, &shifts, dst);
            }
            let state = &data.states[i * ROBOT_DOF..(i + 1) * ROBOT_DOF];
            let noise = if config.state_noise > 0.0 {
                state_noise(config.seed, epoch, i, config.state_noise)
            } else {
                [0.0; ROBOT_DOF]
            };
            for (d, out) in noisy[slot * ROBOT_DOF..(slot + 1) * ROBOT_DOF].iter_mut().enumerate() {
                *out = state[d] + noise[d] * config.state_norm.std[d];
            }
        }
        let inputs: Vec<SampleInput<'_>> = batch
            .iter()
            .enumerate()
            .map(|(slot, &i)| SampleInput {
                images: &shifted[slot * data.image_len..(slot + 1) * data.image_len],
                state: &noisy[slot * ROBOT_DOF..(slot + 1) * ROBOT_DOF],
                task: usize::from(data.task[i]),
                advantage: data.advantage[i],
                time_s: data.times[i],
            })
            .collect();
        let (images, low) = model.encode(&inputs)?;
        let mut target = Vec::with_capacity(batch.len() * chunk_len);
        for &i in batch {
            if config.kind == ModelKind::Value {
                target.push(data.values[i]);
                continue;
            }
            let chunk = &data.actions[i * chunk_len..(i + 1) * chunk_len];
            target.extend(chunk.iter().enumerate().map(|(k, v)| config.action_norm.apply(k % ROBOT_DOF, *v)));
        }
        let target = Tensor::from_vec(target, (batch.len(), chunk_len), model.device())?;
        let labels = match config.shape.object_head {
            true => Some(batch_labels(model, data, batch)?),
            false => None,
        };
        let teacher = match (&labels, config.teacher_poses) {
            (Some(l), true) => Some((teacher_poses(model, batch, epoch, l)?, &l.1)),
            _ => None,
        };
        let given = teacher.as_ref().map(|(poses, weights)| GivenObjects { poses, weights });
        let gradient = match epoch <= config.object_encoder_epochs {
            true => ActionGradient::StopsAtHead,
            false => ActionGradient::ReachesEncoder,
        };
        let every_task = config.every_task_labels && config.object_weight > 0.0;
        let forward = model.net.forward_training(&images, &low, given, gradient, every_task)?;
        let (actions, objects) = (forward.actions, forward.objects);
        let error = (actions - target)?.abs()?;
        let mut loss = match &loss_weights {
            Some(w) => error.broadcast_mul(w)?.mean_all()?,
            None => error.mean_all()?,
        };
        // With every task's labels the object loss is over all of them (the sample's
        // own task among them); otherwise over its own task's.
        let object_term = match (forward.every_task_objects, objects.filter(|_| config.object_weight > 0.0), &labels) {
            (Some(every), _, Some(_)) => Some(object_loss(&every, &batch_every_task_labels(model, data, batch)?)?),
            (None, Some(predicted), Some(labels)) => Some(object_loss(&predicted, labels)?),
            _ => None,
        };
        if let Some(term) = object_term {
            loss = (loss + term * f64::from(config.object_weight))?;
        }
        sum += f64::from(loss.to_scalar::<f32>()?);
        batches += 1;
        adam.backward_step(&loss)?;
        bar.inc(batch.len() as u64);
        bar.set_message(format!("loss {:.4}", sum / batches as f64));
    }
    bar.finish_and_clear();
    Ok(EpochRecord {
        epoch,
        loss: sum / batches.max(1) as f64,
        seconds: t0.elapsed().as_secs_f64(),
        samples: data.len(),
        cpu_seconds: Some(control::cpu_time::cpu_seconds(libc::RUSAGE_SELF) - cpu0).filter(|s| s.is_finite()),
    })
}
