//! The built-in policy as a whole: its network, variables and configuration; the input
//! encoding shared by training and inference; and the [`BuiltinPolicy`] that the
//! policy process serves through the bridge.

use std::path::Path;

use anyhow::{Context, Result, bail};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use control::joint::GRIPPERS;
use policy_bridge::protocol::ObservationView;
use rayon::prelude::*;

use super::checkpoint::{CheckpointPaths, ModelKind, PolicyConfig, ROBOT_DOF};
use super::network::{GivenObjects, PolicyNet, unfold, unfolded_len};
use super::objects::{OBJECT_LABELS, ObjectLabel, ToolKinematics};
use super::optim::seeded_init;
use super::samples::downsample_chw;
use sim_twin::ArmKind;

/// Pixel normalisation: `(x / 255 - 0.5) / 0.25`.
fn pixel(v: u8) -> f32 {
    (f32::from(v) / 255.0 - 0.5) * 4.0
}

/// Seconds of episode time per unit of the time input.
const TIME_SCALE_S: f32 = 10.0;

/// A policy network with its variables and configuration.
pub struct Model {
    /// Configuration (shape, vocabulary, normalisation, history).
    pub config: PolicyConfig,
    /// The variables (weights and biases).
    pub vars: VarMap,
    /// The network.
    pub net: PolicyNet,
    /// The tools' forward kinematics, for a network with the object head.
    tools: Option<ToolKinematics>,
    device: Device,
}

/// One sample's inputs before batching.
pub struct SampleInput<'a> {
    /// Images, u8 CHW, cameras stacked.
    pub images: &'a [u8],
    /// Joint state, ALOHA order.
    pub state: &'a [f32],
    /// Task index in the vocabulary.
    pub task: usize,
    /// Advantage condition.
    pub advantage: bool,
    /// Seconds since the episode started.
    pub time_s: f32,
}

impl Model {
    /// A freshly initialised model (seeded).
    pub fn new(config: PolicyConfig) -> Result<Model> {
        let device = Device::Cpu;
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &device);
        let net = PolicyNet::new(vb, &config.shape, &device)?;
        seeded_init(&vars, config.seed, &device)?;
        let tools = match config.shape.object_head {
            true => Some(ToolKinematics::new(ArmKind::from_name(&config.arm)?)?),
            false => None,
        };
        Ok(Model { config, vars, net, tools, device })
    }

    /// Loads a checkpoint folder: `policy.json` checked (format, robot dimension), then
    /// the weights, which must match its shape.
    pub fn load(dir: &Path) -> Result<Model> {
        let paths = CheckpointPaths { dir: dir.to_path_buf() };
        let config = paths.read_config()?;
        let mut model = Model::new(config)?;
        model
            .vars
            .load(paths.model())
            .with_context(|| format!("{}: weights do not match policy.json", paths.model().display()))?;
        Ok(model)
    }

    /// Loads only the weights of `dir` into this model (a fine-tune's start); the shapes
    /// must agree.
    pub fn load_weights(&mut self, dir: &Path) -> Result<()> {
        let paths = CheckpointPaths { dir: dir.to_path_buf() };
        let theirs = paths.read_config()?;
        if theirs.shape != self.config.shape || theirs.cameras != self.config.cameras {
            bail!(
                "{}: its network ({:?}, cameras {:?}) differs from the one asked for ({:?}, cameras {:?})",
                dir.display(),
                theirs.shape,
                theirs.cameras,
                self.config.shape,
                self.config.cameras
            );
        }
        self.vars.load(paths.model()).with_context(|| format!("{}", paths.model().display()))?;
        Ok(())
    }

    /// The device tensors live on (the CPU).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Batches inputs: the unfolded images [E * B * cells, unfolded_len] (E the
    /// network's encoders, camera-major) and the low-dimensional vector [B, low_dim].
    pub fn encode(&self, inputs: &[SampleInput<'_>]) -> Result<(Tensor, Tensor)> {
        let shape = &self.config.shape;
        let plane = shape.image_size * shape.image_size;
        let image_len = 3 * shape.cameras * plane;
        let (encoders, per_encoder) = (shape.encoders(), shape.cameras_per_encoder());
        let mut low = Vec::with_capacity(inputs.len() * shape.low_dim());
        for input in inputs {
            if input.images.len() != image_len || input.state.len() != ROBOT_DOF || input.task >= shape.tasks {
                bail!(
                    "a sample does not fit the network: {} image bytes (want {image_len}), state dimension {} \
                     (want {ROBOT_DOF}), task {} of {}",
                    input.images.len(),
                    input.state.len(),
                    input.task,
                    shape.tasks
                );
            }
            low.extend(input.state.iter().enumerate().map(|(d, v)| self.config.state_norm.apply(d, *v)));
            low.extend((0..shape.tasks).map(|t| if t == input.task { 1.0 } else { 0.0 }));
            low.push(if input.advantage { 1.0 } else { -1.0 });
            if shape.time_input {
                low.push(input.time_s / TIME_SCALE_S);
            }
            if let (Some(kinematics), Some(norm)) = (&self.tools, &self.config.tool_norm) {
                let tools = kinematics.tools(input.state);
                low.extend(tools.iter().enumerate().map(|(d, v)| norm.apply(d, *v)));
            }
        }
        let b = inputs.len();
        let row = unfolded_len(per_encoder);
        let (span, per_sample) = (3 * per_encoder * plane, self.net.cells() * row);
        let value: [f32; 256] = std::array::from_fn(|v| pixel(v as u8));
        // Encoder after encoder (camera-major), sample after sample within each, unfolded
        // on every core: serial, it was a tenth of a training step.
        let mut unfolded = vec![0.0f32; encoders * b * per_sample];
        unfolded.par_chunks_mut(per_sample).enumerate().for_each(|(j, out)| {
            let (e, i) = (j / b, j % b);
            unfold(&inputs[i].images[e * span..(e + 1) * span], 3 * per_encoder, shape.image_size, &value, out);
        });
        Ok((
            Tensor::from_vec(unfolded, (encoders * b * self.net.cells(), row), &self.device)?,
            Tensor::from_vec(low, (b, shape.low_dim()), &self.device)?,
        ))
    }

    /// Normalised object labels (the object head's target and input scale) for `labels`
    /// (one [`OBJECT_LABELS`] row each, table frame) of samples of tasks `tasks` (each
    /// task has its own normalisation), [B, OBJECT_LABELS].
    pub fn object_tensor(&self, labels: &[[f32; OBJECT_LABELS]], tasks: &[usize]) -> Result<Tensor> {
        let Some(norms) = &self.config.object_norm else { bail!("this checkpoint has no object head") };
        let mut flat = Vec::with_capacity(labels.len() * OBJECT_LABELS);
        for (label, task) in labels.iter().zip(tasks) {
            let Some(norm) = norms.get(*task) else { bail!("task {task} is not in the checkpoint's vocabulary") };
            flat.extend(label.iter().enumerate().map(|(d, v)| norm.apply(d, *v)));
        }
        Ok(Tensor::from_vec(flat, (labels.len(), OBJECT_LABELS), &self.device)?)
    }

    /// The object head's poses for `inputs` (denormalised: m and cos / sin, table frame).
    pub fn predict_objects(&self, inputs: &[SampleInput<'_>]) -> Result<Vec<[f32; OBJECT_LABELS]>> {
        let Some(norms) = &self.config.object_norm else { bail!("this checkpoint has no object head") };
        let (images, low) = self.encode(inputs)?;
        let Some(objects) = self.net.forward_with_objects(&images, &low, None)?.1 else {
            bail!("this checkpoint has no object head")
        };
        // `encode` checked every task against the vocabulary, which `check` sized `norms` to.
        Ok(objects
            .to_vec2::<f32>()?
            .iter()
            .zip(inputs)
            .map(|(row, input)| std::array::from_fn(|d| norms[input.task].invert(d, row[d])))
            .collect())
    }

    /// Action chunks for `inputs`, denormalized: one `horizon x 14` chunk each.
    pub fn predict(&self, inputs: &[SampleInput<'_>]) -> Result<Vec<Vec<[f32; ROBOT_DOF]>>> {
        self.predict_with_objects(inputs, None)
    }

    /// [`Model::predict`], with the action head reading `objects` (one label row and its
    /// weights per input, table frame; see [`crate::objects::frame_label`]) in place of
    /// the object head's prediction where the weight is 1: the upper-bound diagnostic
    /// (true poses) or a probe (edited ones). Never a policy result.
    pub fn predict_with_objects(
        &self,
        inputs: &[SampleInput<'_>],
        objects: Option<&[ObjectLabel]>,
    ) -> Result<Vec<Vec<[f32; ROBOT_DOF]>>> {
        if self.config.kind != ModelKind::Policy {
            bail!("this checkpoint is a value model, not a policy");
        }
        let (images, low) = self.encode(inputs)?;
        let tasks: Vec<usize> = inputs.iter().map(|i| i.task).collect();
        let given = match objects {
            Some(o) => {
                let labels: Vec<[f32; OBJECT_LABELS]> = o.iter().map(|l| l.0).collect();
                let weights: Vec<f32> = o.iter().flat_map(|l| l.1).collect();
                let weights = Tensor::from_vec(weights, (o.len(), OBJECT_LABELS), &self.device)?;
                Some((self.object_tensor(&labels, &tasks)?, weights))
            }
            None => None,
        };
        let given = given.as_ref().map(|(poses, weights)| GivenObjects { poses, weights });
        let out = self.net.forward_with_objects(&images, &low, given)?.0.to_vec2::<f32>()?;
        let norm = &self.config.action_norm;
        let delta = self.config.delta_actions;
        Ok(out
            .iter()
            .zip(inputs)
            .map(|(row, input)| {
                row.chunks_exact(ROBOT_DOF)
                    .map(|a| {
                        std::array::from_fn(|d| {
                            let v = norm.invert(d, a[d]);
                            if delta && !GRIPPERS.contains(&d) {
                                v + input.state.get(d).copied().unwrap_or(0.0)
                            } else {
                                v
                            }
                        })
                    })
                    .collect()
            })
            .collect())
    }

    /// V(o, l) for `inputs` (value models only), in [-1, 0] by training.
    pub fn values(&self, inputs: &[SampleInput<'_>]) -> Result<Vec<f32>> {
        if self.config.kind != ModelKind::Value {
            bail!("this checkpoint is a policy, not a value model");
        }
        let (images, low) = self.encode(inputs)?;
        Ok(self.net.forward(&images, &low)?.flatten_all()?.to_vec1::<f32>()?)
    }

    /// Index of `prompt` in the vocabulary (exact, then ignoring case and outer spaces).
    pub fn task_index(&self, prompt: &str) -> Option<usize> {
        let tasks = &self.config.tasks;
        tasks
            .iter()
            .position(|t| t == prompt)
            .or_else(|| tasks.iter().position(|t| t.trim().eq_ignore_ascii_case(prompt.trim())))
    }
}

/// The built-in policy behind the bridge: observations in, 50 x 14 chunks out, run
/// with the positive advantage condition unless the observation asks otherwise.
pub struct BuiltinPolicy {
    model: Model,
    scratch: Vec<u8>,
}

impl BuiltinPolicy {
    /// Loads the checkpoint at `dir` (errors name the file and what is wrong, e.g. an
    /// action dimension other than 14).
    pub fn load(dir: &Path) -> Result<BuiltinPolicy> {
        let model = Model::load(dir)?;
        if model.config.kind != ModelKind::Policy {
            bail!("{} is a value model, not a policy", dir.display());
        }
        Ok(BuiltinPolicy::new(model))
    }

    /// Serves an already loaded model.
    pub fn new(model: Model) -> BuiltinPolicy {
        BuiltinPolicy { model, scratch: Vec::new() }
    }

    /// The model served.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// One chunk for `obs`.
    pub fn chunk(&mut self, obs: &ObservationView<'_>) -> Result<Vec<[f32; ROBOT_DOF]>> {
        self.chunk_with_objects(obs, None)
    }

    /// One chunk for `obs` with the action head reading `objects` instead of the object
    /// head's prediction ([`Model::predict_with_objects`]; a diagnostic, never a result).
    pub fn chunk_with_objects(
        &mut self,
        obs: &ObservationView<'_>,
        objects: Option<&ObjectLabel>,
    ) -> Result<Vec<[f32; ROBOT_DOF]>> {
        let input = network_input(&self.model, &mut self.scratch, obs)?;
        let objects = objects.map(std::slice::from_ref);
        let mut chunks = self.model.predict_with_objects(std::slice::from_ref(&input), objects)?;
        chunks.pop().ok_or_else(|| anyhow::anyhow!("the network returned no chunk"))
    }

    /// The object head's poses for `obs` (checkpoints with an object head).
    pub fn objects(&mut self, obs: &ObservationView<'_>) -> Result<[f32; OBJECT_LABELS]> {
        let input = network_input(&self.model, &mut self.scratch, obs)?;
        let mut poses = self.model.predict_objects(std::slice::from_ref(&input))?;
        poses.pop().ok_or_else(|| anyhow::anyhow!("the network returned no poses"))
    }

    /// The spatial soft-argmax keypoints the network computes for `obs`: for each
    /// encoder, K image x then K image y, in [-1, 1] of the keypoint maps (x right, y
    /// down). For tools that ask what the perception resolves (e.g.
    /// `rsi/examples/probe_keypoints.rs`).
    pub fn keypoints(&mut self, obs: &ObservationView<'_>) -> Result<Vec<f32>> {
        let input = network_input(&self.model, &mut self.scratch, obs)?;
        let (images, _) = self.model.encode(std::slice::from_ref(&input))?;
        Ok(self.model.net.keypoints(&images, 1)?.flatten_all()?.to_vec1::<f32>()?)
    }
}

/// `obs` as the network's input: the checkpoint's cameras box-filtered to its image
/// size into `scratch`, the state, the task and the advantage condition.
fn network_input<'a>(model: &Model, scratch: &'a mut Vec<u8>, obs: &'a ObservationView<'_>) -> Result<SampleInput<'a>> {
    let config = &model.config;
    let Some(task) = model.task_index(obs.prompt) else {
        bail!("instruction {:?} is not one this checkpoint was trained on: {:?}", obs.prompt, config.tasks);
    };
    let s = config.shape.image_size;
    scratch.resize(3 * config.cameras.len() * s * s, 0);
    for (k, name) in config.cameras.iter().enumerate() {
        let Some((_, img)) = obs.images.iter().find(|(n, _)| n == name) else {
            bail!("the observation has no image `{name}` (the checkpoint uses {:?})", config.cameras);
        };
        if img.rgb.len() != img.height * img.width * 3 || img.height == 0 || img.width == 0 {
            bail!("image `{name}` is {}x{} with {} bytes", img.width, img.height, img.rgb.len());
        }
        downsample_chw(img.rgb, img.height, img.width, s, &mut scratch[k * 3 * s * s..(k + 1) * 3 * s * s]);
    }
    Ok(SampleInput {
        images: scratch,
        state: &obs.state,
        task,
        advantage: obs.advantage.unwrap_or(true),
        time_s: obs.step as f32 / config.fps as f32,
    })
}

impl policy_bridge::Policy for BuiltinPolicy {
    fn metadata(&self) -> serde_json::Value {
        let c = &self.model.config;
        serde_json::json!({
            "policy": "embodirsi-builtin",
            "action_dim": c.shape.action_dim,
            "action_horizon": c.shape.horizon,
            "cameras": c.cameras,
            "tasks": c.tasks,
            // It box-filters whatever size it gets to its own: send images as taken.
            (policy_bridge::openpi::RESIZES_IMAGES_KEY): true,
        })
    }

    fn infer(&mut self, obs: &ObservationView<'_>) -> std::result::Result<Vec<[f32; ROBOT_DOF]>, String> {
        self.chunk(obs).map_err(|e| format!("{e:#}"))
    }
}
