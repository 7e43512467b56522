//! The episode model: what every recorder stores, per frame (50 Hz) and per episode.

use std::collections::BTreeMap;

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

/// One RGB camera image, row-major from the top-left, 3 bytes per pixel; or, from a
/// camera that sends JPEG (UVC MJPEG), that JPEG as it came.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraImage {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// RGB bytes (`width * height * 3`); empty when `jpeg` holds the image.
    pub rgb: Vec<u8>,
    /// The camera's own JPEG of this image: a dataset stores it as is (no decode, no
    /// re-encode on the recording path), a reader decodes it to `rgb`.
    pub jpeg: Option<std::sync::Arc<[u8]>>,
    /// Which frame of its camera this is and its age at the recorded tick (cameras that
    /// run at their own rate); datasets with camera timing store it per row.
    pub timing: Option<FrameTiming>,
}

/// Which frame of a camera an image is, and how old it was when recorded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameTiming {
    /// The camera's frame sequence number.
    pub seq: u64,
    /// Its age at the recorded tick, ms.
    pub age_ms: f32,
}

impl CameraImage {
    /// An RGB image.
    pub fn from_rgb(width: usize, height: usize, rgb: Vec<u8>) -> CameraImage {
        CameraImage { width, height, rgb, jpeg: None, timing: None }
    }

    /// A camera's JPEG of `width` x `height`, kept encoded.
    pub fn from_jpeg(width: usize, height: usize, jpeg: std::sync::Arc<[u8]>) -> CameraImage {
        CameraImage { width, height, rgb: Vec::new(), jpeg: Some(jpeg), timing: None }
    }

    /// The same image, naming its camera frame and age.
    pub fn with_timing(mut self, timing: FrameTiming) -> CameraImage {
        self.timing = Some(timing);
        self
    }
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
    /// The action actually sent (after the limiter). In a DART-perturbed demonstration
    /// (`embodirsi collect --perturb-rad`) it is the sent action less the detour, so the
    /// program's clean target: the label, while `state` shows the detoured arm.
    pub action: [f32; DOF],
    /// Active command source.
    pub source: Source,
    /// The operator commanded (LeRobot `intervention`).
    pub intervention: bool,
    /// A correction commanded.
    pub recovery: bool,
    /// The limiter changed the command.
    pub limited: bool,
    /// The advantage label z_t of eq. td_advantage, in datasets annotated with one (the
    /// `advantage` column); `None` elsewhere.
    pub advantage: Option<bool>,
    /// Camera images in the dataset's camera order (may be empty when it has none).
    pub images: Vec<CameraImage>,
    /// Privileged, training-only labels of twin datasets: the pose of every object of
    /// the dataset's [`crate::lerobot::DatasetSpec::privileged_objects`], in turn,
    /// [`OBJECT_POSE_LEN`] values each: x, y, z (m) then the unit quaternion w, x, y, z,
    /// in the table frame (the twin's world frame: z up, z = 0 on the tabletop). Empty
    /// where the dataset has none (the robot, LeRobot data). No policy input, export or
    /// served observation reads it; learners may, for auxiliary losses.
    pub privileged_object_poses: Vec<f32>,
}

/// Values per object in [`RecordedFrame::privileged_object_poses`].
pub const OBJECT_POSE_LEN: usize = 7;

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
    /// The reset draw: per reset group, the sampled offset (x m, y m, yaw rad).
    #[serde(default)]
    pub reset: BTreeMap<String, [f64; 3]>,
    /// Gate, recovery and outcome events, in time order (written as JSON per episode).
    #[serde(default)]
    pub events: Vec<EpisodeEvent>,
}

/// What happened during an episode that the paper counts separately: recovery requests,
/// executed corrections, final outcomes, and gate verdicts with their reasons.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEvent {
    /// Time from the episode start, s.
    pub time_s: f64,
    /// What kind.
    pub kind: EpisodeEventKind,
    /// Why, in words (the gate's or monitor's reason).
    pub reason: String,
}

/// Kinds of [`EpisodeEvent`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEventKind {
    /// The monitor asked for a recovery (accepted or not: see `reason`).
    RecoveryRequest,
    /// A correction was executed.
    Correction,
    /// A gate decided (continue / recover / complete) with its reason.
    Gate,
    /// The operator took over or handed back.
    Takeover,
    /// The episode's final outcome.
    Outcome,
    /// A fault interrupted the episode (a camera that stopped or went stale); `reason`
    /// names what failed.
    Fault,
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

impl EpisodeEvent {
    /// The episode event a loop event amounts to, if any: gate verdicts (recovery
    /// requests among them), corrections starting and ending, operator takeovers and
    /// hand-backs, and completion. `start_ns` is the episode's start on the loop clock.
    pub fn from_loop(e: &control::TimedEvent, start_ns: u64) -> Option<EpisodeEvent> {
        use control::{DecisionKind, Event};
        let time_s = e.time_ns.saturating_sub(start_ns) as f64 * 1e-9;
        let (kind, reason) = match e.event {
            Event::Gate { decision, verdict } => {
                let kind = match decision.kind {
                    DecisionKind::Recover => EpisodeEventKind::RecoveryRequest,
                    _ => EpisodeEventKind::Gate,
                };
                let verdict = serde_json::to_string(&verdict).unwrap_or_default();
                (kind, format!("{:?} at confidence {:.2}: {verdict}", decision.kind, decision.confidence))
            }
            Event::SourceChanged { from, to, .. } if to == Source::Recovery || from == Source::Recovery => {
                let what = if to == Source::Recovery { "correction started" } else { "correction ended" };
                (EpisodeEventKind::Correction, format!("{what} ({} -> {})", source_name(from), source_name(to)))
            }
            Event::SourceChanged { from, to, .. } if to == Source::Operator || from == Source::Operator => {
                let what = if to == Source::Operator { "operator took over" } else { "operator handed back" };
                (EpisodeEventKind::Takeover, format!("{what} ({} -> {})", source_name(from), source_name(to)))
            }
            Event::EpisodeComplete => (EpisodeEventKind::Outcome, "completion accepted".to_string()),
            _ => return None,
        };
        Some(EpisodeEvent { time_s, kind, reason })
    }
}
