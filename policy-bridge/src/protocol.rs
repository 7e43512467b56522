//! What crosses the bridge: observations out of the loop, action chunks back.

use control::DOF;

use crate::error::BridgeError;

/// Version of our own framing (shared-memory transport, metadata key on websockets).
pub const PROTOCOL_VERSION: u32 = 1;
/// Default action horizon (openpi's ALOHA policies: 50).
pub const DEFAULT_HORIZON: usize = 50;
/// ALOHA camera names, in order.
pub const CAMERAS: [&str; 3] = ["cam_high", "cam_left_wrist", "cam_right_wrist"];

/// An RGB image, row-major HWC, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Height, px.
    pub height: usize,
    /// Width, px.
    pub width: usize,
    /// `height * width * 3` bytes.
    pub rgb: Vec<u8>,
}

/// One observation: only what the real robot has (never simulator object poses).
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Joint positions, ALOHA order (rad; grippers 0 = closed .. 1 = open).
    pub state: [f32; DOF],
    /// Camera images by name (`cam_high`, `cam_left_wrist`, `cam_right_wrist`).
    pub images: Vec<(String, Image)>,
    /// Language instruction.
    pub prompt: String,
    /// Advantage condition for advantage-conditioned policies (None: unconditioned).
    pub advantage: Option<bool>,
    /// Episode id.
    pub episode: u64,
    /// Policy step (50 Hz) the observation was taken at; the reply's chunk starts here.
    pub step: u64,
    /// Loop time of the observation, ns.
    pub timestamp_ns: u64,
}

/// An image borrowed from where it lies (shared memory, a decoded frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageView<'a> {
    /// Height, px.
    pub height: usize,
    /// Width, px.
    pub width: usize,
    /// `height * width * 3` bytes, HWC.
    pub rgb: &'a [u8],
}

/// An observation whose images are borrowed: what a policy sees. Over shared memory
/// the images are read in place, never copied on the policy's side.
#[derive(Clone, Debug, PartialEq)]
pub struct ObservationView<'a> {
    /// Joint positions, ALOHA order.
    pub state: [f32; DOF],
    /// Camera images by name.
    pub images: Vec<(&'a str, ImageView<'a>)>,
    /// Language instruction.
    pub prompt: &'a str,
    /// Advantage condition.
    pub advantage: Option<bool>,
    /// Episode id.
    pub episode: u64,
    /// Policy step of the observation.
    pub step: u64,
    /// Loop time, ns.
    pub timestamp_ns: u64,
}

impl Observation {
    /// The observation as a policy sees it.
    pub fn view(&self) -> ObservationView<'_> {
        ObservationView {
            state: self.state,
            images: self
                .images
                .iter()
                .map(|(n, i)| (n.as_str(), ImageView { height: i.height, width: i.width, rgb: &i.rgb }))
                .collect(),
            prompt: &self.prompt,
            advantage: self.advantage,
            episode: self.episode,
            step: self.step,
            timestamp_ns: self.timestamp_ns,
        }
    }
}

impl ObservationView<'_> {
    /// An owned copy.
    pub fn to_owned(&self) -> Observation {
        Observation {
            state: self.state,
            images: self
                .images
                .iter()
                .map(|(n, i)| (n.to_string(), Image { height: i.height, width: i.width, rgb: i.rgb.to_vec() }))
                .collect(),
            prompt: self.prompt.to_string(),
            advantage: self.advantage,
            episode: self.episode,
            step: self.step,
            timestamp_ns: self.timestamp_ns,
        }
    }
}

/// A policy's answer: `actions[k]` is the target for policy step `start_step + k`.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionReply {
    /// Policy step of `actions[0]`.
    pub start_step: u64,
    /// Joint targets, H x 14.
    pub actions: Vec<[f32; DOF]>,
    /// The policy's own inference time, ms.
    pub infer_ms: f64,
    /// The server's time from request to reply, ms (where it reports one).
    pub server_ms: Option<f64>,
}

impl ActionReply {
    /// Checks the chunk: 1..=64 steps (what the loop executes), all finite.
    pub fn validate(&self) -> Result<(), BridgeError> {
        if self.actions.is_empty() || self.actions.len() > control::MAX_CHUNK_LEN {
            return Err(BridgeError::BadReply(format!(
                "{} actions, expected 1..={}",
                self.actions.len(),
                control::MAX_CHUNK_LEN
            )));
        }
        if let Some(k) = self.actions.iter().position(|a| a.iter().any(|v| !v.is_finite())) {
            return Err(BridgeError::BadReply(format!("action {k} holds a non-finite value")));
        }
        Ok(())
    }

    /// As a chunk the control loop executes.
    pub fn to_chunk(&self) -> Result<control::ActionChunk, BridgeError> {
        self.validate()?;
        let targets: Vec<control::JointVector> =
            self.actions.iter().map(|a| control::JointVector(a.map(|v| v as f64))).collect();
        control::ActionChunk::from_slice(self.start_step, &targets)
            .map_err(|e| BridgeError::BadReply(format!("not a chunk: {e:?}")))
    }
}

/// A policy: observations in, action chunks out.
pub trait Policy: Send {
    /// Metadata the server sends on connect (openpi: e.g. `reset_pose`).
    fn metadata(&self) -> serde_json::Value {
        serde_json::json!({})
    }

    /// One inference. An `Err` reaches the client as a server error.
    fn infer(&mut self, obs: &ObservationView<'_>) -> Result<Vec<[f32; DOF]>, String>;
}

/// Returns the observed state `horizon` times: the bridge's echo policy for tests and
/// benchmarks.
#[derive(Clone, Debug)]
pub struct EchoPolicy {
    /// Steps per chunk.
    pub horizon: usize,
}

impl Policy for EchoPolicy {
    fn infer(&mut self, obs: &ObservationView<'_>) -> Result<Vec<[f32; DOF]>, String> {
        Ok(vec![obs.state; self.horizon])
    }
}

/// Resizes to `size` x `size` keeping the aspect ratio, padding with black, as openpi's
/// `image_tools.resize_with_pad` (bilinear).
pub fn resize_with_pad(image: &Image, size: usize) -> Image {
    if image.height == size && image.width == size {
        return image.clone();
    }
    let scale = (size as f64 / image.height.max(1) as f64).min(size as f64 / image.width.max(1) as f64);
    let (h, w) = (
        ((image.height as f64 * scale).round() as usize).max(1),
        ((image.width as f64 * scale).round() as usize).max(1),
    );
    let (top, left) = ((size - h.min(size)) / 2, (size - w.min(size)) / 2);
    let mut out = vec![0u8; size * size * 3];
    let sample = |y: f64, x: f64, c: usize| -> f64 {
        let (y0, x0) = (y.floor().max(0.0) as usize, x.floor().max(0.0) as usize);
        let (y1, x1) = ((y0 + 1).min(image.height - 1), (x0 + 1).min(image.width - 1));
        let (fy, fx) = (y - y0 as f64, x - x0 as f64);
        let p = |yy: usize, xx: usize| image.rgb[3 * (yy * image.width + xx) + c] as f64;
        p(y0, x0) * (1.0 - fy) * (1.0 - fx)
            + p(y0, x1) * (1.0 - fy) * fx
            + p(y1, x0) * fy * (1.0 - fx)
            + p(y1, x1) * fy * fx
    };
    if image.height == 0 || image.width == 0 || image.rgb.len() < image.height * image.width * 3 {
        return Image { height: size, width: size, rgb: out };
    }
    for y in 0..h.min(size) {
        let sy = ((y as f64 + 0.5) / scale - 0.5).clamp(0.0, (image.height - 1) as f64);
        for x in 0..w.min(size) {
            let sx = ((x as f64 + 0.5) / scale - 0.5).clamp(0.0, (image.width - 1) as f64);
            for c in 0..3 {
                out[3 * ((top + y) * size + left + x) + c] = sample(sy, sx, c).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    Image { height: size, width: size, rgb: out }
}
