//! The built-in policy network, in candle on the CPU.
//!
//! Why candle: it is Hugging Face's Rust tensor library, small enough to build on a
//! laptop with no BLAS, with reverse-mode autodiff, CPU kernels threaded by rayon and
//! safetensors checkpoints (the format LeRobot and openpi use). burn would work as well
//! but builds several times longer for what this network needs.
//!
//! Perception is learned: a small convolutional encoder over the camera images
//! (stacked along the channels, 48 x 48 px by default) ends in a spatial soft-argmax, one
//! expected image position per feature map (the keypoints of Levine et al. 2016), so
//! that the policy head sees where things are rather than what colour they are. Nothing
//! else reaches it but what a real robot has: the 14 joint positions, the instruction
//! (as one of the tasks the checkpoint was trained on) and the advantage condition.
//! Value models also see the time since the episode started (progress is a function of
//! it); policies do not by default: a policy told the time can follow its
//! demonstrations' timetable, and one that runs late then acts for a later phase than it
//! is in. The head, a two-layer MLP, predicts a whole action chunk (`horizon` x 14
//! normalized joint targets, ALOHA / ACT style).
//!
//! [`NetShape::per_camera`] gives each camera its own encoder and keypoints in its own
//! image (robomimic's layout) instead of the stacked cameras' one encoder, whose
//! keypoints each mix the three views. The variants measured against these defaults
//! (per-camera encoders, 4 x 4 patches, a wider head, FiLM, what the keypoints hold) are
//! in docs/results/learner.md.

use candle_core::{D, DType, Device, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};
use serde::{Deserialize, Serialize};

use super::layer_ops::{add_bias, data_matmul_t, relu};

/// Sizes of the network (stored in the checkpoint's `policy.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetShape {
    /// Side of the square input images, px.
    pub image_size: usize,
    /// Cameras stacked along the channels (3 each).
    pub cameras: usize,
    /// Keypoints of the spatial soft-argmax (feature maps of the last conv layer).
    pub keypoints: usize,
    /// Tasks of the one-hot instruction input.
    pub tasks: usize,
    /// Joint-state and action dimension (14 for ALOHA).
    pub action_dim: usize,
    /// Action steps per chunk.
    pub horizon: usize,
    /// Width of the MLP head.
    pub hidden: usize,
    /// One output (a value model) instead of an action chunk.
    #[serde(default)]
    pub value_head: bool,
    /// The time since the episode started is an input (value models; policies only if
    /// asked, and every checkpoint written before this field).
    #[serde(default = "yes")]
    pub time_input: bool,
    /// Each camera has its own encoder and [`NetShape::keypoints`] keypoints in its own
    /// image (robomimic's layout); otherwise the cameras are stacked along the channels
    /// into one encoder whose keypoints mix the views (every checkpoint written before
    /// this field).
    #[serde(default)]
    pub per_camera: bool,
    /// Factor on the keypoint coordinates before the head (1: as they are, every
    /// checkpoint written before this field). An object's keypoint moves about 0.02 of
    /// the [-1, 1] image range per cm at 48 px while the state inputs are standardised;
    /// a larger factor lets the head's updates reach the object's position sooner.
    #[serde(default = "one")]
    pub keypoint_gain: f32,
    /// The object bottleneck: an object head predicts the task's source and target
    /// poses ([`crate::objects::OBJECT_LABELS`]) from the keypoints and the task, and the action head
    /// reads that prediction and the tools' positions from the forward kinematics
    /// ([`crate::objects::TOOL_INPUTS`], part of the low-dimensional input). False in
    /// every checkpoint written before this field.
    #[serde(default)]
    pub object_head: bool,
    /// The raw keypoints reach the action head too (always without
    /// [`NetShape::object_head`]); without them, all it knows of the images is the
    /// predicted object poses.
    #[serde(default = "yes")]
    pub head_keypoints: bool,
    /// With [`NetShape::object_head`]: the action head reads a keypoint set of its own,
    /// this many per encoder, in place of the object head's keypoints: a second spatial
    /// soft-argmax over the same encoder features, whose maps only the action loss
    /// trains, so the object loss cannot pull the cues the actions use (the arm, the
    /// grasp) onto the objects. 0: none (every checkpoint written before this field).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub action_keypoints: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

fn yes() -> bool {
    true
}

fn one() -> f32 {
    1.0
}

impl NetShape {
    /// Width of the low-dimensional input: state, task one-hot, advantage and, if
    /// [`NetShape::time_input`], time.
    pub fn low_dim(&self) -> usize {
        let tools = if self.object_head { crate::objects::TOOL_INPUTS } else { 0 };
        self.action_dim + self.tasks + 1 + usize::from(self.time_input) + tools
    }

    /// Width of the object head's input: the keypoints and the task one-hot (which
    /// object is the task's source is the instruction's to say, not the image's).
    pub fn object_in(&self) -> usize {
        self.total_keypoints().saturating_mul(2).saturating_add(self.tasks)
    }

    /// Width of the action head's input: the keypoints (unless dropped), the predicted
    /// object poses (with the object head) and the low-dimensional input.
    pub fn head_in(&self) -> usize {
        let keypoints = match (self.object_head, self.action_keypoints, self.head_keypoints) {
            (true, n, _) if n > 0 => n.saturating_mul(self.encoders()).saturating_mul(2),
            (true, _, false) => 0,
            _ => 2 * self.total_keypoints(),
        };
        let objects = if self.object_head { crate::objects::OBJECT_LABELS } else { 0 };
        keypoints.saturating_add(objects).saturating_add(self.low_dim())
    }

    /// Keypoints in all: [`NetShape::keypoints`] per encoder.
    pub fn total_keypoints(&self) -> usize {
        self.keypoints * self.encoders()
    }

    /// Image encoders: one per camera, or one over the stacked cameras.
    pub fn encoders(&self) -> usize {
        if self.per_camera { self.cameras } else { 1 }
    }

    /// Cameras each encoder sees.
    pub fn cameras_per_encoder(&self) -> usize {
        if self.per_camera { 1 } else { self.cameras }
    }

    /// Outputs per sample: `horizon * action_dim`, or 1 for a value model.
    pub fn out_dim(&self) -> usize {
        if self.value_head { 1 } else { self.horizon * self.action_dim }
    }

    /// Weights and biases the network of this shape holds (saturating: a shape read
    /// from a file is counted before anything is allocated for it).
    pub fn parameters(&self) -> usize {
        let dense = |inputs: usize, outputs: usize| inputs.saturating_add(1).saturating_mul(outputs);
        let encoder = dense(unfolded_len(self.cameras_per_encoder()), WIDTH)
            .saturating_add(dense(WIDTH, WIDTH))
            .saturating_add(dense(WIDTH, self.keypoints))
            .saturating_add(if self.object_head && self.action_keypoints > 0 {
                dense(WIDTH, self.action_keypoints)
            } else {
                0
            });
        let objects = match self.object_head {
            true => dense(self.object_in(), OBJECT_HIDDEN)
                .saturating_add(dense(OBJECT_HIDDEN, crate::objects::OBJECT_LABELS)),
            false => 0,
        };
        encoder
            .saturating_mul(self.encoders())
            .saturating_add(objects)
            .saturating_add(dense(self.head_in(), self.hidden))
            .saturating_add(dense(self.hidden, self.hidden))
            .saturating_add(dense(self.hidden, self.out_dim()))
    }
}

/// Stride of the encoder's cells, px: one keypoint-map cell per 4 x 4 px.
pub const PATCH: usize = 4;
/// Side of each cell's receptive window, px (centred on the cell, zero padded).
pub const WINDOW: usize = 8;
/// Channels of the encoder's feature maps.
const WIDTH: usize = 64;
/// Width of the object head's hidden layer.
const OBJECT_HIDDEN: usize = 128;

/// Keypoint encoder(s) + MLP head.
///
/// Each encoder is a convolutional network whose first layer is an 8 x 8, stride 4
/// convolution, given as its unfolded input (one row of [`WINDOW`]^2 pixels per
/// cell, made while batching: [`unfold`]) so that the network is matrix products
/// only, followed by two 1 x 1 convolutions to the keypoint maps. candle's CPU
/// `conv2d`, `cat` and `narrow` backward passes run 5-8x slower than these products.
/// The layers go through [`super::layer_ops`], which skips the gradients candle's
/// autodiff would compute for nothing (the images', among them) and keeps its values
/// bit for bit.
/// With [`NetShape::per_camera`] there is one encoder per camera, and the unfolded
/// input holds every camera's rows in turn (camera-major).
pub struct PolicyNet {
    encoders: Vec<[Linear; 3]>,
    /// Per encoder, the maps of the action head's own keypoints
    /// ([`NetShape::action_keypoints`]; empty without them).
    action_maps: Vec<Linear>,
    /// The object head ([`NetShape::object_head`]).
    objects: Option<[Linear; 2]>,
    head_keypoints: bool,
    /// Where the task one-hot sits in the low-dimensional input: (first column, width).
    task_columns: (usize, usize),
    head: [Linear; 3],
    keypoint_gain: f32,
    side: usize,
    /// Image x and y of every cell of the keypoint maps, in [-1, 1], shape [1, 1, h*w].
    grid: (Tensor, Tensor),
}

/// Values per cell of the unfolded input: `3 * cameras * WINDOW^2`.
pub fn unfolded_len(cameras: usize) -> usize {
    3 * cameras * WINDOW * WINDOW
}

/// Unfolds one CHW image (`channels` planes of `size` x `size` u8 pixels, each mapped
/// through `value`, the input normalisation) into `(size / PATCH)^2` rows of
/// `channels * WINDOW^2` values, zero outside the image. `out` holds exactly that.
pub fn unfold(chw: &[u8], channels: usize, size: usize, value: &[f32; 256], out: &mut [f32]) {
    let g = size / PATCH;
    let pad = (WINDOW - PATCH) / 2;
    let mut at = 0;
    for gy in 0..g {
        for gx in 0..g {
            // The window's first column; a window inside the image copies whole runs.
            let x0 = (gx * PATCH) as isize - pad as isize;
            let inside_x = x0 >= 0 && x0 as usize + WINDOW <= size;
            for c in 0..channels {
                let plane = &chw[c * size * size..(c + 1) * size * size];
                for wy in 0..WINDOW {
                    let run = &mut out[at..at + WINDOW];
                    at += WINDOW;
                    let y = (gy * PATCH + wy) as isize - pad as isize;
                    if y < 0 || y as usize >= size {
                        run.fill(0.0);
                        continue;
                    }
                    let row = &plane[y as usize * size..(y as usize + 1) * size];
                    if inside_x {
                        for (o, p) in run.iter_mut().zip(&row[x0 as usize..x0 as usize + WINDOW]) {
                            *o = value[usize::from(*p)];
                        }
                    } else {
                        for (wx, o) in run.iter_mut().enumerate() {
                            let x = x0 + wx as isize;
                            *o = if x >= 0 && (x as usize) < size { value[usize::from(row[x as usize])] } else { 0.0 };
                        }
                    }
                }
            }
        }
    }
}

impl PolicyNet {
    /// Builds the network's variables under `vb` (`enc1..3`, `fc1`, `fc2`, `out`). The
    /// image side must be a multiple of [`PATCH`].
    pub fn new(vb: VarBuilder<'_>, shape: &NetShape, device: &Device) -> Result<PolicyNet> {
        if !shape.image_size.is_multiple_of(PATCH) || shape.image_size < 2 * PATCH {
            return Err(candle_core::Error::Msg(format!(
                "image size {} px must be a multiple of {PATCH} and at least {}",
                shape.image_size,
                2 * PATCH
            )));
        }
        let side = shape.image_size / PATCH;
        let cells: Vec<(f32, f32)> = (0..side * side)
            .map(|i| {
                let (row, col) = (i / side, i % side);
                let at = |k: usize| 2.0 * k as f32 / (side - 1) as f32 - 1.0;
                (at(col), at(row))
            })
            .collect();
        let xs: Vec<f32> = cells.iter().map(|c| c.0).collect();
        let ys: Vec<f32> = cells.iter().map(|c| c.1).collect();
        let grid =
            (Tensor::from_vec(xs, (1, 1, side * side), device)?, Tensor::from_vec(ys, (1, 1, side * side), device)?);
        let encoder = |vb: VarBuilder<'_>| -> Result<[Linear; 3]> {
            Ok([
                linear(unfolded_len(shape.cameras_per_encoder()), WIDTH, vb.pp("enc1"))?,
                linear(WIDTH, WIDTH, vb.pp("enc2"))?,
                linear(WIDTH, shape.keypoints, vb.pp("enc3"))?,
            ])
        };
        // The stacked encoder keeps its names (`enc1..3`) so older checkpoints load.
        let encoders = if shape.per_camera {
            (0..shape.cameras).map(|c| encoder(vb.pp(format!("cam{c}")))).collect::<Result<Vec<_>>>()?
        } else {
            vec![encoder(vb.clone())?]
        };
        let action_maps = match shape.object_head && shape.action_keypoints > 0 {
            true if shape.per_camera => (0..shape.cameras)
                .map(|c| linear(WIDTH, shape.action_keypoints, vb.pp(format!("cam{c}")).pp("act3")))
                .collect::<Result<Vec<_>>>()?,
            true => vec![linear(WIDTH, shape.action_keypoints, vb.pp("act3"))?],
            false => Vec::new(),
        };
        let objects = match shape.object_head {
            true => Some([
                linear(shape.object_in(), OBJECT_HIDDEN, vb.pp("obj1"))?,
                linear(OBJECT_HIDDEN, crate::objects::OBJECT_LABELS, vb.pp("obj2"))?,
            ]),
            false => None,
        };
        Ok(PolicyNet {
            encoders,
            action_maps,
            objects,
            head_keypoints: !shape.object_head || shape.head_keypoints,
            task_columns: (shape.action_dim, shape.tasks),
            head: [
                linear(shape.head_in(), shape.hidden, vb.pp("fc1"))?,
                linear(shape.hidden, shape.hidden, vb.pp("fc2"))?,
                linear(shape.hidden, shape.out_dim(), vb.pp("out"))?,
            ],
            keypoint_gain: shape.keypoint_gain,
            side,
            grid,
        })
    }

    /// Cells per image (`(S / PATCH)^2`).
    pub fn cells(&self) -> usize {
        self.side * self.side
    }

    /// Keypoints of `b` samples given their unfolded images ([E * B * cells, row], E
    /// the encoders, see [`unfold`]): [B, 2 E K], for each encoder x then y in [-1, 1].
    pub fn keypoints(&self, unfolded: &Tensor, b: usize) -> Result<Tensor> {
        Ok(self.encode(unfolded, b, ActionGradient::ReachesEncoder)?.0)
    }

    /// [`PolicyNet::keypoints`], and the action head's own keypoints ([B, 2 E A], A =
    /// [`NetShape::action_keypoints`], laid out alike) when the network has them; with
    /// [`ActionGradient::StopsAtHead`] their gradient trains their maps, not the encoder.
    fn encode(&self, unfolded: &Tensor, b: usize, gradient: ActionGradient) -> Result<(Tensor, Option<Tensor>)> {
        let rows = b * self.cells();
        let mut parts = Vec::with_capacity(2 * self.encoders.len());
        let mut action_parts = Vec::with_capacity(2 * self.action_maps.len());
        for (e, layers) in self.encoders.iter().enumerate() {
            // A narrow along rows of the input (not a variable) is a contiguous view.
            let input = if self.encoders.len() == 1 { unfolded.clone() } else { unfolded.narrow(0, e * rows, rows)? };
            let h = relu(&affine(&input, &layers[0], Input::Data)?)?;
            let h = relu(&affine(&h, &layers[1], Input::Computed)?)?;
            self.soft_argmax(&affine(&h, &layers[2], Input::Computed)?, b, &mut parts)?;
            if let Some(maps) = self.action_maps.get(e) {
                let h = match gradient {
                    ActionGradient::ReachesEncoder => h,
                    ActionGradient::StopsAtHead => h.detach(),
                };
                self.soft_argmax(&affine(&h, maps, Input::Computed)?, b, &mut action_parts)?;
            }
        }
        let action = match action_parts.is_empty() {
            true => None,
            false => Some(Tensor::cat(&action_parts, 1)?),
        };
        Ok((Tensor::cat(&parts, 1)?, action))
    }

    /// The expected image x and y of each of `maps`' ([B * cells, K]) K maps, pushed to
    /// `parts` as [B, K] each.
    fn soft_argmax(&self, maps: &Tensor, b: usize, parts: &mut Vec<Tensor>) -> Result<()> {
        let k = maps.dim(1)?;
        let maps = maps.reshape((b, self.cells(), k))?.transpose(1, 2)?.contiguous()?; // [B, K, cells]
        let p = candle_nn::ops::softmax(&maps, D::Minus1)?;
        parts.push(p.broadcast_mul(&self.grid.0)?.sum(D::Minus1)?);
        parts.push(p.broadcast_mul(&self.grid.1)?.sum(D::Minus1)?);
        Ok(())
    }

    /// `unfolded`: [E * B * cells, row] (see [`PolicyNet::keypoints`]); `low`: [B,
    /// low_dim]. Returns the normalized action chunk, [B, horizon * action_dim].
    pub fn forward(&self, unfolded: &Tensor, low: &Tensor) -> Result<Tensor> {
        Ok(self.forward_with_objects(unfolded, low, None)?.0)
    }

    /// [`PolicyNet::forward`], and with the object head its normalised object poses
    /// [B, OBJECT_LABELS]. `given` replaces the predicted poses the action head reads
    /// where its weights are 1 (see [`GivenObjects`]): the true ones while training
    /// with teacher poses and in the upper-bound diagnostic, or edited ones in a probe;
    /// never in a policy result.
    pub fn forward_with_objects(
        &self,
        unfolded: &Tensor,
        low: &Tensor,
        given: Option<GivenObjects<'_>>,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let out = self.forward_training(unfolded, low, given, ActionGradient::ReachesEncoder, false)?;
        Ok((out.actions, out.objects))
    }

    /// [`PolicyNet::forward_with_objects`], with the choice of whether the action loss's
    /// gradient reaches the image encoder and the object head (the values are the same
    /// either way), and, with `every_task`, the object head asked for every task of the
    /// vocabulary on each sample ([`Forward::every_task_objects`]).
    pub fn forward_training(
        &self,
        unfolded: &Tensor,
        low: &Tensor,
        given: Option<GivenObjects<'_>>,
        gradient: ActionGradient,
        every_task: bool,
    ) -> Result<Forward> {
        let b = low.dim(0)?;
        let gain = f64::from(self.keypoint_gain);
        let (keypoints, action_keypoints) = self.encode(unfolded, b, gradient)?;
        let keypoints = (keypoints * gain)?;
        let action_keypoints = action_keypoints.map(|k| k * gain).transpose()?;
        let low = low.to_dtype(DType::F32)?;
        let object_head = |keypoints: &Tensor, task: &Tensor| -> Result<Option<Tensor>> {
            let Some([hidden, out]) = &self.objects else { return Ok(None) };
            let h = relu(&affine(&Tensor::cat(&[keypoints, task], 1)?, hidden, Input::Computed)?)?;
            Ok(Some(affine(&h, out, Input::Computed)?))
        };
        let predicted = object_head(&keypoints, &low.narrow(1, self.task_columns.0, self.task_columns.1)?)?;
        let every_task_objects = match every_task && self.objects.is_some() {
            true => {
                // Each sample's keypoints once per task, beside that task's one-hot:
                // [B * T, 2K] and [B * T, T], sample-major.
                let (tasks, width) = (self.task_columns.1, keypoints.dim(1)?);
                let tiled = keypoints
                    .unsqueeze(1)?
                    .broadcast_as((b, tasks, width))?
                    .contiguous()?
                    .reshape((b * tasks, width))?;
                let eye = Tensor::eye(tasks, DType::F32, keypoints.device())?;
                let onehots =
                    eye.unsqueeze(0)?.broadcast_as((b, tasks, tasks))?.contiguous()?.reshape((b * tasks, tasks))?;
                object_head(&tiled, &onehots)?
            }
            false => None,
        };
        let seen = |t: &Tensor| match gradient {
            ActionGradient::ReachesEncoder => t.clone(),
            ActionGradient::StopsAtHead => t.detach(),
        };
        // The action head's own keypoints: the object loss never reaches them.
        let head_keypoints = match action_keypoints {
            Some(own) => Some(own),
            None if self.head_keypoints => Some(seen(&keypoints)),
            None => None,
        };
        let mut parts: Vec<&Tensor> = Vec::with_capacity(3);
        if let Some(k) = &head_keypoints {
            parts.push(k);
        }
        let read = match (predicted.as_ref().map(seen), given) {
            (Some(p), Some(g)) => Some((g.poses.mul(g.weights)? + p.mul(&g.weights.affine(-1.0, 1.0)?)?)?),
            (Some(p), None) => Some(p),
            (None, _) => None,
        };
        if let Some(r) = &read {
            parts.push(r);
        }
        parts.push(&low);
        let z = Tensor::cat(&parts, 1)?;
        let z = relu(&affine(&z, &self.head[0], Input::Computed)?)?;
        let z = relu(&affine(&z, &self.head[1], Input::Computed)?)?;
        Ok(Forward { actions: affine(&z, &self.head[2], Input::Computed)?, objects: predicted, every_task_objects })
    }
}

/// What [`PolicyNet::forward_training`] computes.
pub struct Forward {
    /// The normalised action chunks, [B, horizon * action_dim].
    pub actions: Tensor,
    /// With the object head, its normalised poses for each sample's own task, [B,
    /// OBJECT_LABELS].
    pub objects: Option<Tensor>,
    /// When asked for, with the object head: its poses for every task of the vocabulary
    /// on each sample, [B * T, OBJECT_LABELS], sample-major (row `i * T + t` is sample
    /// `i` asked for task `t`).
    pub every_task_objects: Option<Tensor>,
}

/// Whether the action loss trains the image encoder (and the object head) or only the
/// action head.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionGradient {
    /// The action loss trains the whole network (the default).
    ReachesEncoder,
    /// The action head reads the keypoints and the predicted poses without passing its
    /// gradient back: the encoder and the object head learn from the object loss alone.
    StopsAtHead,
}

/// Object poses handed to the action head in place of the object head's: `poses` where
/// `weights` is 1, the prediction where it is 0 (both [B, OBJECT_LABELS], the poses
/// normalised as the labels are).
#[derive(Clone, Copy)]
pub struct GivenObjects<'a> {
    /// The poses, normalised.
    pub poses: &'a Tensor,
    /// 1 where a pose replaces the prediction, 0 where the prediction stays.
    pub weights: &'a Tensor,
}

/// Where a layer's input comes from: data (no gradient wanted) or the network.
#[derive(Clone, Copy)]
enum Input {
    Data,
    Computed,
}

/// `x · wᵀ + b` of a linear layer, as `Linear::forward` computes it, through the ops of
/// [`super::layer_ops`] that skip the gradients nothing reads.
fn affine(x: &Tensor, layer: &Linear, input: Input) -> Result<Tensor> {
    let bias = layer.bias().ok_or_else(|| candle_core::Error::Msg("a layer of the network has no bias".into()))?;
    let product = match input {
        Input::Data => data_matmul_t(x, layer.weight())?,
        Input::Computed => x.matmul(&layer.weight().t()?)?,
    };
    add_bias(&product, bias)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unfolding_gives_each_cell_its_zero_padded_window() {
        let (channels, size) = (3, 16);
        let chw: Vec<u8> = (0..channels * size * size).map(|i| (i * 37 % 251) as u8).collect();
        let value: [f32; 256] = std::array::from_fn(|v| v as f32 + 0.5);
        let (g, pad) = (size / PATCH, (WINDOW - PATCH) / 2);
        let mut out = vec![f32::NAN; g * g * unfolded_len(1)];
        unfold(&chw, channels, size, &value, &mut out);
        let mut zeros = 0;
        for (i, got) in out.iter().enumerate() {
            let (cell, rest) = (i / unfolded_len(1), i % unfolded_len(1));
            let (c, wy, wx) = (rest / (WINDOW * WINDOW), rest / WINDOW % WINDOW, rest % WINDOW);
            let y = (cell / g * PATCH + wy) as isize - pad as isize;
            let x = (cell % g * PATCH + wx) as isize - pad as isize;
            let inside = (0..size as isize).contains(&y) && (0..size as isize).contains(&x);
            let want =
                if inside { value[usize::from(chw[c * size * size + y as usize * size + x as usize])] } else { 0.0 };
            zeros += usize::from(!inside);
            assert_eq!(got.to_bits(), want.to_bits(), "cell {cell}, channel {c}, window ({wy}, {wx})");
        }
        // The border cells' windows reach outside on every side.
        assert!(zeros > 0 && zeros < out.len() / 2);
    }

    /// The variable of `vars` named `name`.
    fn var(vars: &candle_nn::VarMap, name: &str) -> Tensor {
        let data = vars.data().lock().unwrap();
        data.get(name).unwrap_or_else(|| panic!("no variable {name}")).as_tensor().clone()
    }

    #[test]
    fn the_action_heads_own_keypoints_are_out_of_the_object_losss_reach() {
        let shape = NetShape {
            image_size: 16,
            cameras: 1,
            keypoints: 4,
            tasks: 2,
            action_dim: 14,
            horizon: 2,
            hidden: 8,
            value_head: false,
            time_input: false,
            per_camera: false,
            keypoint_gain: 1.0,
            object_head: true,
            head_keypoints: true,
            action_keypoints: 3,
        };
        let device = Device::Cpu;
        let vars = candle_nn::VarMap::new();
        let net = PolicyNet::new(VarBuilder::from_varmap(&vars, DType::F32, &device), &shape, &device).unwrap();
        crate::optim::seeded_init(&vars, 7, &device).unwrap();
        let counted: usize = vars.all_vars().iter().map(|v| v.elem_count()).sum();
        assert_eq!(counted, shape.parameters());
        // The head reads the action set (2 x 3), not the object set (2 x 4).
        let fc1 = var(&vars, "fc1.weight");
        assert_eq!(fc1.dims()[1], 2 * 3 + crate::objects::OBJECT_LABELS + shape.low_dim());

        let b = 2;
        let rows = b * net.cells();
        let pixels: Vec<f32> = (0..rows * unfolded_len(1)).map(|i| ((i * 31 % 17) as f32) / 17.0 - 0.5).collect();
        let unfolded = Tensor::from_vec(pixels, (rows, unfolded_len(1)), &device).unwrap();
        let low: Vec<f32> = (0..b * shape.low_dim()).map(|i| (i % 5) as f32 * 0.1).collect();
        let low = Tensor::from_vec(low, (b, shape.low_dim()), &device).unwrap();
        let grad_norm = |loss: &Tensor, name: &str| -> f32 {
            let grads = loss.backward().unwrap();
            grads.get(&var(&vars, name)).map_or(0.0, |g| g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap())
        };
        for gradient in [ActionGradient::ReachesEncoder, ActionGradient::StopsAtHead] {
            let out = net.forward_training(&unfolded, &low, None, gradient, false).unwrap();
            let object_loss = out.objects.unwrap().sqr().unwrap().sum_all().unwrap();
            let action_loss = out.actions.sqr().unwrap().sum_all().unwrap();
            assert_eq!(grad_norm(&object_loss, "act3.weight"), 0.0);
            assert!(grad_norm(&object_loss, "enc3.weight") > 0.0);
            assert!(grad_norm(&action_loss, "act3.weight") > 0.0);
            // The encoder's trunk takes the action loss through the action set unless
            // it is held back.
            let trunk = grad_norm(&action_loss, "enc2.weight") > 0.0;
            assert_eq!(trunk, gradient == ActionGradient::ReachesEncoder, "{gradient:?}");
        }
    }
}
