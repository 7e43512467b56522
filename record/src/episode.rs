//! The episode model: what every recorder stores, per frame (50 Hz) and per episode.

use control::{DOF, Source};
use serde::{Deserialize, Serialize};

/// Where an episode comes from (paper sec. 3: demonstrations, rollouts, corrections, HIL, evaluation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DataSource {
    /// A validated expert demonstration.
    Demo,
    /// A policy rollout without correction.
    Rollout,
    /// A policy rollout with Collaborative Error Correction.
    RolloutWithCorrection,
    /// Human-in-the-loop collection on the robot.
    Hil,
    /// Autonomous evaluation.
    Evaluation,
}

impl DataSource {
    /// The name written to datasets.
    pub fn as_str(self) -> &'static str {
        match self {
            DataSource::Demo => "demo",
            DataSource::Rollout => "rollout",
            DataSource::RolloutWithCorrection => "rollout_with_correction",
            DataSource::Hil => "hil",
            DataSource::Evaluation => "evaluation",
        }
    }
}

/// One RGB camera image, row-major from the top-left, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraImage {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// RGB bytes.
    pub rgb: Vec<u8>,
}

/// One recorded frame (at the recording rate, 50 Hz).
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedFrame {
    /// Joint positions (rad; grippers normalized), ALOHA order.
    pub state: [f32; DOF],
    /// Joint velocities (rad/s).
    pub velocity: [f32; DOF],
    /// Joint efforts (N*m).
    pub effort: [f32; DOF],
    /// The action actually sent (after the limiter).
    pub action: [f32; DOF],
    /// Active command source.
    pub source: Source,
    /// The operator commanded (LeRobot `intervention`).
    pub intervention: bool,
    /// A correction commanded.
    pub recovery: bool,
    /// The limiter changed the command.
    pub limited: bool,
    /// Camera images in the dataset's camera order (may be empty when it has none).
    pub images: Vec<CameraImage>,
}

/// Everything about one episode that is not per frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    /// Language instruction (LeRobot task).
    pub task: String,
    /// Scene id.
    pub scene: String,
    /// Configuration id (which reset draw / grid cell).
    pub config_id: String,
    /// Seed of the reset.
    pub seed: u64,
    /// RSI round.
    pub round: u32,
    /// Where the episode comes from.
    pub data_source: DataSource,
    /// Outcome, when judged.
    pub success: Option<bool>,
    /// Stable identity across datasets (for accumulation: each episode counted once).
    pub episode_id: String,
}

/// Name of a control source as written per frame (`control_source`).
pub fn source_name(source: Source) -> &'static str {
    match source {
        Source::Hold => "hold",
        Source::Policy => "policy",
        Source::Recovery => "recovery",
        Source::Operator => "operator",
        Source::Stopped => "stopped",
    }
}
