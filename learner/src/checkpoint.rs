//! Checkpoints of the built-in policy: a folder with `model.safetensors` (weights),
//! `optimizer.safetensors` (Adam moments, for resuming), `policy.json` (the network's
//! shape, cameras, instruction vocabulary, normalisation and training history) and
//! `loss.png`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use super::network::NetShape;

/// `policy.json`'s `format`.
pub const FORMAT: &str = "embodirsi-builtin-policy";
/// `policy.json`'s `version`.
pub const VERSION: u32 = 1;
/// Joint-state and action dimension of the robot (ALOHA: 2 x (6 joints + gripper)).
pub const ROBOT_DOF: usize = control::DOF;

/// What a checkpoint predicts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Action chunks (the built-in policy).
    #[default]
    Policy,
    /// The task-conditioned value V(o, l) of eq. td_advantage: normalized negative steps
    /// to success, in [-1, 0] (RECAP's target).
    Value,
}

/// Per-dimension mean and standard deviation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizer {
    /// Mean per dimension.
    pub mean: Vec<f32>,
    /// Standard deviation per dimension (floored, never 0).
    pub std: Vec<f32>,
}

impl Normalizer {
    /// Mean and SD of `values` taken `dim` at a time; SDs floored at `floor`.
    pub fn fit(values: &[f32], dim: usize, floor: f32) -> Normalizer {
        let n = (values.len() / dim).max(1) as f64;
        let mut mean = vec![0f64; dim];
        let mut sq = vec![0f64; dim];
        for row in values.chunks_exact(dim) {
            for (d, v) in row.iter().enumerate() {
                mean[d] += f64::from(*v);
                sq[d] += f64::from(*v) * f64::from(*v);
            }
        }
        let mean: Vec<f64> = mean.iter().map(|m| m / n).collect();
        let std = sq.iter().zip(&mean).map(|(s, m)| ((s / n - m * m).max(0.0).sqrt() as f32).max(floor)).collect();
        Normalizer { mean: mean.iter().map(|m| *m as f32).collect(), std }
    }

    /// `(v - mean) / std` for dimension `d`.
    pub fn apply(&self, d: usize, v: f32) -> f32 {
        (v - self.mean[d]) / self.std[d]
    }

    /// `v * std + mean` for dimension `d`.
    pub fn invert(&self, d: usize, v: f32) -> f32 {
        v * self.std[d] + self.mean[d]
    }
}

/// One epoch of the training history.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpochRecord {
    /// Epoch number, from 1.
    pub epoch: u32,
    /// Mean training loss (L1 on normalized actions).
    pub loss: f64,
    /// Wall seconds the epoch took.
    pub seconds: f64,
    /// Samples it saw.
    pub samples: usize,
    /// CPU seconds of the process during the epoch, all threads (absent in older
    /// checkpoints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_seconds: Option<f64>,
}

/// Everything about a checkpoint but its tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Policy or value model.
    #[serde(default)]
    pub kind: ModelKind,
    /// Value models: steps to success that map to -1 (targets are clamped there).
    #[serde(default)]
    pub value_horizon: usize,
    /// Network sizes.
    pub shape: NetShape,
    /// Cameras stacked into the input, in order.
    pub cameras: Vec<String>,
    /// Instruction vocabulary: the task one-hot's order.
    pub tasks: Vec<String>,
    /// Policy rate, Hz (the chunk's step).
    pub fps: u32,
    /// Joint-state normalisation.
    pub state_norm: Normalizer,
    /// Action normalisation.
    pub action_norm: Normalizer,
    /// Seed of the initialisation and the shuffles.
    pub seed: u64,
    /// Learning rate.
    pub lr: f64,
    /// Batch size.
    pub batch: usize,
    /// A sample every `stride` frames.
    pub stride: usize,
    /// Training images are shifted by up to this many px per camera (0: none; older
    /// checkpoints trained without).
    #[serde(default)]
    pub shift_px: usize,
    /// Which cameras the shift moved (all of them in older checkpoints).
    #[serde(default)]
    pub shift_cameras: super::augment::ShiftCameras,
    /// Training states had Gaussian noise of this many standard deviations on every arm
    /// joint ([`super::augment::state_noise`]; 0: none, older checkpoints).
    #[serde(default)]
    pub state_noise: f32,
    /// Factor on the grippers' terms of the L1 action loss (1: every joint alike, as older
    /// checkpoints trained; [`super::train::TrainOptions::gripper_weight`]).
    #[serde(default = "unit_weight")]
    pub gripper_weight: f32,
    /// The policy predicts each arm joint's target relative to the joint state it was
    /// asked in (rad; grippers stay absolute, 0..1), as openpi's delta actions for
    /// ALOHA; its `action_norm` is of those differences. False in older checkpoints.
    #[serde(default)]
    pub delta_actions: bool,
    /// Learning-rate schedule over the checkpoint's epochs.
    #[serde(default)]
    pub lr_schedule: super::augment::LrSchedule,
    /// With the object head: the normalisation of its labels, one per task of
    /// [`PolicyConfig::tasks`] ([`crate::objects::OBJECT_LABELS`] entries each: within a
    /// task the objects move a few cm, across tasks they are different objects), and
    /// of the tools' positions ([`crate::objects::TOOL_INPUTS`]), fitted on the training set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_norm: Option<Vec<Normalizer>>,
    /// See [`PolicyConfig::object_norm`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_norm: Option<Normalizer>,
    /// Factor on the object head's loss (mean squared error on the normalised labels,
    /// where labels exist) added to the action loss.
    #[serde(default)]
    pub object_weight: f32,
    /// While training, the action head read the true object poses (with
    /// [`PolicyConfig::pose_noise`]) where a sample has them, instead of the object
    /// head's: it learns to act on poses while the object head learns to see them
    /// ("learning by cheating"). At inference it reads the object head's, always.
    #[serde(default)]
    pub teacher_poses: bool,
    /// Gaussian noise on those teacher poses, in standard deviations of each value's
    /// per-task normalisation.
    #[serde(default)]
    pub pose_noise: f32,
    /// The first this many epochs, the action loss trained only the action head: the
    /// image encoder and the object head learnt from the object loss alone, so that the
    /// keypoints settle on the objects before the actions shape them.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub object_encoder_epochs: u32,
    /// The object loss covered every task's objects on every frame, not only the
    /// frame's own task's: a frame of one task's demonstration shows the other tasks'
    /// objects where their resets put them, whatever the arm does there, so the head
    /// learns to place each object from its image, not from a hand ending on it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub every_task_labels: bool,
    /// The arm model whose forward kinematics gives the tools' positions (`piper`,
    /// `vx300s`).
    #[serde(default = "default_arm")]
    pub arm: String,
    /// Epochs the schedule spans (the `--epochs` the checkpoint began with, or a larger
    /// one a resume asked for).
    #[serde(default)]
    pub planned_epochs: u32,
    /// Datasets trained on, in order (rounds append).
    pub datasets: Vec<String>,
    /// The checkpoint this one started from (`--init`), if any.
    pub init: Option<String>,
    /// Training history of this checkpoint (not of its `init`).
    pub history: Vec<EpochRecord>,
}

impl PolicyConfig {
    /// Checks format, version and that the checkpoint drives this robot.
    pub fn check(&self, at: &Path) -> Result<()> {
        if self.format != FORMAT {
            bail!("{}: format {:?} is not {FORMAT:?}", at.display(), self.format);
        }
        if self.version != VERSION {
            bail!("{}: version {} (this build reads {VERSION})", at.display(), self.version);
        }
        if self.shape.action_dim != ROBOT_DOF {
            bail!(
                "{}: the checkpoint's action dimension is {}, this robot has {ROBOT_DOF} (two arms x 6 joints + gripper)",
                at.display(),
                self.shape.action_dim
            );
        }
        if self.shape.value_head != (self.kind == ModelKind::Value) {
            bail!(
                "{}: a {:?} checkpoint must {}have a value head",
                at.display(),
                self.kind,
                if self.shape.value_head { "not " } else { "" }
            );
        }
        if self.kind == ModelKind::Value && self.value_horizon == 0 {
            bail!("{}: a value model needs value_horizon > 0", at.display());
        }
        let dims = [self.state_norm.mean.len(), self.state_norm.std.len(), self.action_norm.mean.len()];
        if dims.iter().any(|d| *d != ROBOT_DOF) || self.action_norm.std.len() != ROBOT_DOF {
            bail!("{}: normalisation vectors must have {ROBOT_DOF} entries", at.display());
        }
        if self.shape.tasks != self.tasks.len() || self.shape.cameras != self.cameras.len() {
            bail!("{}: shape disagrees with its task or camera list", at.display());
        }
        let patch = super::network::PATCH;
        if self.shape.horizon == 0 || self.shape.image_size < 2 * patch || !self.shape.image_size.is_multiple_of(patch)
        {
            bail!(
                "{}: horizon must be > 0 and the image side a multiple of {patch} px, at least {}",
                at.display(),
                2 * patch
            );
        }
        // Sizes the network is built from, bounded before anything is allocated: a
        // policy.json is a file anyone may hand over.
        let s = &self.shape;
        let sizes = [
            ("shape.image_size", s.image_size, MAX_IMAGE_SIDE),
            ("shape.cameras", s.cameras, MAX_CAMERAS),
            ("shape.keypoints", s.keypoints, MAX_WIDTH),
            ("shape.hidden", s.hidden, MAX_WIDTH),
            ("shape.tasks", s.tasks, MAX_TASKS),
            ("shape.horizon", s.horizon, control::MAX_CHUNK_LEN),
            ("value_horizon", self.value_horizon, 100_000),
        ];
        for (name, value, most) in sizes {
            if value > most {
                bail!("{}: {name} = {value}: at most {most}", at.display());
            }
        }
        if s.keypoints == 0 || s.hidden == 0 || s.cameras == 0 {
            bail!("{}: shape.keypoints, shape.hidden and shape.cameras must be > 0", at.display());
        }
        if s.parameters() > MAX_PARAMETERS {
            bail!("{}: the shape holds {} parameters: at most {MAX_PARAMETERS}", at.display(), s.parameters());
        }
        if !(s.keypoint_gain.is_finite() && s.keypoint_gain > 0.0) {
            bail!("{}: shape.keypoint_gain = {}: expected a finite gain > 0", at.display(), s.keypoint_gain);
        }
        if !(1..=1000).contains(&self.fps) {
            bail!("{}: fps = {}: expected 1..=1000 Hz", at.display(), self.fps);
        }
        let mut norms = vec![("state_norm", &self.state_norm), ("action_norm", &self.action_norm)];
        if s.object_head {
            let (Some(objects), Some(tools)) = (&self.object_norm, &self.tool_norm) else {
                bail!("{}: a checkpoint with an object head needs object_norm and tool_norm", at.display());
            };
            let sized = |n: &Normalizer, d: usize| n.mean.len() == d && n.std.len() == d;
            let per_task = objects.len() == self.tasks.len();
            if !per_task
                || !objects.iter().all(|n| sized(n, crate::objects::OBJECT_LABELS))
                || !sized(tools, crate::objects::TOOL_INPUTS)
            {
                bail!(
                    "{}: object_norm must hold one normaliser of {} entries per task ({}), tool_norm {} entries",
                    at.display(),
                    crate::objects::OBJECT_LABELS,
                    self.tasks.len(),
                    crate::objects::TOOL_INPUTS
                );
            }
            if sim_twin::ArmKind::from_name(&self.arm).is_err() {
                bail!("{}: arm {:?} is not a known arm model (piper, vx300s)", at.display(), self.arm);
            }
            if !(self.pose_noise.is_finite() && self.pose_noise >= 0.0) {
                bail!("{}: pose_noise = {}: expected a finite spread >= 0", at.display(), self.pose_noise);
            }
            if !(self.object_weight.is_finite() && self.object_weight >= 0.0) {
                bail!("{}: object_weight = {}: expected a finite weight >= 0", at.display(), self.object_weight);
            }
            norms.extend(objects.iter().map(|n| ("object_norm", n)));
            norms.push(("tool_norm", tools));
        }
        for (name, n) in norms {
            if n.mean.iter().any(|m| !m.is_finite()) || n.std.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
                bail!("{}: {name}: means must be finite and standard deviations finite and > 0", at.display());
            }
        }
        Ok(())
    }
}

/// Largest input image side a checkpoint may ask for, px.
pub const MAX_IMAGE_SIDE: usize = 1024;
/// Most cameras a checkpoint may stack.
pub const MAX_CAMERAS: usize = 16;
/// Most keypoints or head width.
pub const MAX_WIDTH: usize = 16_384;
/// Most tasks in a checkpoint's vocabulary.
pub const MAX_TASKS: usize = 100_000;
/// Most parameters a checkpoint's network may hold (200 MB of f32; the built-in
/// policies hold about 1 M). Each size may be at its own limit while the product is not.
pub const MAX_PARAMETERS: usize = 50_000_000;

/// Serde default of [`PolicyConfig::gripper_weight`] for checkpoints written before it.
fn unit_weight() -> f32 {
    1.0
}

/// Serde default of [`PolicyConfig::arm`]: the station's default arm.
fn default_arm() -> String {
    "piper".into()
}

/// Serde: leave a zero count out, so that checkpoints without it read as before.
fn is_zero(n: &u32) -> bool {
    *n == 0
}

/// Files of a checkpoint folder.
#[derive(Clone, Debug)]
pub struct CheckpointPaths {
    /// The folder.
    pub dir: PathBuf,
}

impl CheckpointPaths {
    /// `DIR/policy.json`.
    pub fn config(&self) -> PathBuf {
        self.dir.join("policy.json")
    }
    /// `DIR/model.safetensors`.
    pub fn model(&self) -> PathBuf {
        self.dir.join("model.safetensors")
    }
    /// `DIR/optimizer.safetensors`.
    pub fn optimizer(&self) -> PathBuf {
        self.dir.join("optimizer.safetensors")
    }
    /// `DIR/loss.png`.
    pub fn loss_plot(&self) -> PathBuf {
        self.dir.join("loss.png")
    }

    /// Reads and checks `policy.json`.
    pub fn read_config(&self) -> Result<PolicyConfig> {
        let path = self.config();
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{} is not a checkpoint (no readable policy.json)", self.dir.display()))?;
        let config: PolicyConfig =
            serde_json::from_str(&text).with_context(|| format!("{}: not a policy.json", path.display()))?;
        config.check(&path)?;
        Ok(config)
    }

    /// Writes `policy.json` atomically (a crash leaves the previous one).
    pub fn write_config(&self, config: &PolicyConfig) -> Result<()> {
        let tmp = self.dir.join("policy.json.tmp");
        std::fs::write(&tmp, serde_json::to_string_pretty(config)?).with_context(|| format!("{}", tmp.display()))?;
        std::fs::rename(&tmp, self.config()).with_context(|| format!("{}", self.config().display()))
    }
}
