//! The built-in CPU policy of EmbodiRSI and everything that trains or labels for it.
//!
//! - The policy: a keypoint CNN (`network`, with the convolution and soft-argmax
//!   kernels of `layer_ops`) and an action-chunk head, loaded and run as a
//!   [`policy_bridge::Policy`] by `model`; `checkpoint` is its folder format.
//! - Training: `samples` (episodes into normalised samples), `augment` (random shifts,
//!   the learning-rate schedule), `optim` (our Adam, resumable bit for bit), `train`
//!   (epochs, checkpoints, `loss.png` from `plot`).
//! - The value model and advantage labels of eq. td_advantage: `advantage` (the
//!   labels), `annotate` (a labelled copy of a dataset).
//! - `export`: datasets for openpi / LeRobot training, the label as text.
//! - `objects`: the object bottleneck's training-only labels (from a twin dataset's
//!   privileged poses) and the tools' forward kinematics.
//! - `compute_threads`: how many threads one network pass may use.
#![warn(missing_docs)]

pub mod advantage;
pub mod annotate;
pub mod augment;
pub mod checkpoint;
pub mod compute_threads;
pub mod export;
pub mod layer_ops;
pub mod model;
pub mod network;
pub mod objects;
pub mod optim;
pub mod plot;
pub mod samples;
pub mod train;
