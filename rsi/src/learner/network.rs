//! The built-in policy network, in candle on the CPU.
//!
//! Why candle: it is Hugging Face's Rust tensor library, small enough to build on a
//! laptop with no BLAS, with reverse-mode autodiff, CPU kernels threaded by rayon and
//! safetensors checkpoints (the format LeRobot and openpi use). burn would work as well
//! but builds several times longer for what this network needs.
//!
//! Perception is learned: a three-layer CNN over the camera images (stacked along the
//! channels, 48 x 48 px by default) ends in a spatial soft-argmax, one expected image
//! position per feature map (the keypoints of Levine et al. 2016), so that the policy
//! head sees where things are rather than what colour they are. Nothing else reaches
//! it but what a real robot has: the 14 joint positions, the instruction (as one of the
//! tasks the checkpoint was trained on), the advantage condition and the time since the
//! episode started. The head, a two-layer MLP, predicts a whole action chunk
//! (`horizon` x 14 normalized joint targets, ALOHA / ACT style).

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, Linear, VarBuilder, conv2d, linear};
use serde::{Deserialize, Serialize};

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
}

impl NetShape {
    /// Width of the low-dimensional input: state, task one-hot, advantage, time.
    pub fn low_dim(&self) -> usize {
        self.action_dim + self.tasks + 2
    }

    /// Outputs per sample: `horizon * action_dim`.
    pub fn out_dim(&self) -> usize {
        self.horizon * self.action_dim
    }
}

/// Keypoint CNN + MLP head.
pub struct PolicyNet {
    conv: [Conv2d; 3],
    head: [Linear; 3],
    /// Image x and y of every cell of the last feature map, in [-1, 1], shape [1, 1, h*w].
    grid: (Tensor, Tensor),
}

fn conv_out(size: usize, kernel: usize, stride: usize, padding: usize) -> usize {
    (size + 2 * padding - kernel) / stride + 1
}

impl PolicyNet {
    /// Builds the network's variables under `vb` (names `conv1..3`, `fc1`, `fc2`, `out`).
    pub fn new(vb: VarBuilder<'_>, shape: &NetShape, device: &Device) -> Result<PolicyNet> {
        let s2 = |padding| Conv2dConfig { stride: 2, padding, ..Default::default() };
        let s1 = Conv2dConfig { stride: 1, padding: 1, ..Default::default() };
        let conv = [
            conv2d(3 * shape.cameras, 32, 5, s2(2), vb.pp("conv1"))?,
            conv2d(32, 32, 3, s2(1), vb.pp("conv2"))?,
            conv2d(32, shape.keypoints, 3, s1, vb.pp("conv3"))?,
        ];
        let side = conv_out(conv_out(shape.image_size, 5, 2, 2), 3, 2, 1);
        let cells: Vec<(f32, f32)> = (0..side * side)
            .map(|i| {
                let (row, col) = (i / side, i % side);
                let at = |k: usize| if side > 1 { 2.0 * k as f32 / (side - 1) as f32 - 1.0 } else { 0.0 };
                (at(col), at(row))
            })
            .collect();
        let xs: Vec<f32> = cells.iter().map(|c| c.0).collect();
        let ys: Vec<f32> = cells.iter().map(|c| c.1).collect();
        let grid = (
            Tensor::from_vec(xs, (1, 1, side * side), device)?,
            Tensor::from_vec(ys, (1, 1, side * side), device)?,
        );
        let head = [
            linear(2 * shape.keypoints + shape.low_dim(), shape.hidden, vb.pp("fc1"))?,
            linear(shape.hidden, shape.hidden, vb.pp("fc2"))?,
            linear(shape.hidden, shape.out_dim(), vb.pp("out"))?,
        ];
        Ok(PolicyNet { conv, head, grid })
    }

    /// `images`: [B, 3 * cameras, S, S], normalized; `low`: [B, low_dim]. Returns the
    /// normalized action chunk, [B, horizon * action_dim].
    pub fn forward(&self, images: &Tensor, low: &Tensor) -> Result<Tensor> {
        let x = self.conv[0].forward(images)?.relu()?;
        let x = self.conv[1].forward(&x)?.relu()?;
        let x = self.conv[2].forward(&x)?;
        let (b, k, h, w) = x.dims4()?;
        let p = candle_nn::ops::softmax(&x.reshape((b, k, h * w))?, D::Minus1)?;
        let ex = p.broadcast_mul(&self.grid.0)?.sum(D::Minus1)?;
        let ey = p.broadcast_mul(&self.grid.1)?.sum(D::Minus1)?;
        let z = Tensor::cat(&[&ex, &ey, &low.to_dtype(DType::F32)?], 1)?;
        let z = self.head[0].forward(&z)?.relu()?;
        let z = self.head[1].forward(&z)?.relu()?;
        self.head[2].forward(&z)
    }
}
