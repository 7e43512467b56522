//! The stages' keys ([`super::stage`]): what each stage was made from. Each key names the
//! settings that change the stage's artifacts and the digest of what it was built
//! from (`up`), so that keys chain. A field added after runs were made is written only
//! when it differs from what those runs did (`skip_serializing_if`), so that their
//! stages stay valid; the JSON object's fields are sorted, as the digests were taken.

use learner::augment::ShiftCameras;
use learner::train::TrainOptions;
use serde::Serialize;

use crate::attribution::distribution::CollectionDistribution;
use crate::eval::rollout::RolloutOptions;
use crate::monitor::MonitorSettings;

use super::Collection;

fn is_false(b: &bool) -> bool {
    !*b
}

fn is_true(b: &bool) -> bool {
    *b
}

/// Where a run starts: the scene, the arm model, the seed, the recorded image side and
/// the twin's physics revision (stages made with other physics are redone).
#[derive(Serialize)]
pub struct BaseKey<'a> {
    /// Scene id.
    pub scene: &'a str,
    /// Arm model (`Debug` spelling).
    pub arm: String,
    /// A station other than the arm's default layout: its description (the URDF of
    /// mounts, table, model and limits, and the home pose); absent for the default, so
    /// that runs on it keep their keys.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub station: Option<String>,
    /// Master seed.
    pub seed: u64,
    /// Recorded camera side, px.
    pub image_size: usize,
    /// `sim_twin::PHYSICS_REVISION`.
    pub physics: u32,
}

/// [`BaseKey::station`] of `station`: none when it is its arm's default layout.
pub fn station_key(station: &sim_twin::Station) -> anyhow::Result<Option<String>> {
    let describe = |s: &sim_twin::Station| format!("{}\nhome {:?}", s.robot_description(), s.home.0);
    let default = sim_twin::Station::new(station.kind)?;
    let mine = describe(station);
    Ok((mine != describe(&default)).then_some(mine))
}

/// Every training setting that changes a checkpoint.
#[derive(Serialize)]
pub struct NetKey<'a> {
    lr: f64,
    batch: usize,
    seed: u64,
    image: usize,
    cameras: &'a [String],
    keypoints: usize,
    hidden: usize,
    horizon: usize,
    stride: usize,
    shift_px: usize,
    time_input: bool,
    lr_schedule: learner::augment::LrSchedule,
    value_horizon: usize,
    per_task: Option<usize>,
    // Only when set: the stacked network and shifts of every camera are what earlier
    // keys describe.
    #[serde(skip_serializing_if = "is_false")]
    per_camera: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    state_noise: Option<f32>,
    #[serde(skip_serializing_if = "is_false")]
    delta_actions: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    gripper_weight: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    keypoint_gain: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    shift_cameras: Option<ShiftCameras>,
    #[serde(skip_serializing_if = "is_false")]
    object_head: bool,
    #[serde(skip_serializing_if = "is_true")]
    head_keypoints: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    object_weight: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    tool_arm: Option<&'a str>,
    #[serde(skip_serializing_if = "is_false")]
    teacher_poses: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pose_noise: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    object_encoder_epochs: Option<u32>,
}

impl<'a> NetKey<'a> {
    /// The key of `t`'s network and training.
    pub fn of(t: &'a TrainOptions) -> Self {
        NetKey {
            lr: t.lr,
            batch: t.batch,
            seed: t.seed,
            image: t.image_size,
            cameras: &t.cameras,
            keypoints: t.keypoints,
            hidden: t.hidden,
            horizon: t.horizon,
            stride: t.stride,
            shift_px: t.shift_px,
            time_input: t.time_input,
            lr_schedule: t.lr_schedule,
            value_horizon: t.value_horizon,
            per_task: t.per_task,
            per_camera: t.per_camera,
            state_noise: (t.state_noise != 0.0).then_some(t.state_noise),
            delta_actions: t.delta_actions,
            gripper_weight: (t.gripper_weight != 1.0).then_some(t.gripper_weight),
            keypoint_gain: (t.keypoint_gain != 1.0).then_some(t.keypoint_gain),
            shift_cameras: (t.shift_cameras != ShiftCameras::All).then_some(t.shift_cameras),
            object_head: t.object_head,
            head_keypoints: t.head_keypoints || !t.object_head,
            object_weight: t.object_head.then_some(t.object_weight),
            tool_arm: t.object_head.then_some(t.arm.as_str()),
            teacher_poses: t.teacher_poses && t.object_head,
            pose_noise: (t.teacher_poses && t.object_head && t.pose_noise != 0.0).then_some(t.pose_noise),
            object_encoder_epochs: (t.object_head && t.object_encoder_epochs != 0).then_some(t.object_encoder_epochs),
        }
    }
}

/// The monitored rollouts of a round.
#[derive(Serialize)]
pub struct RolloutsKey<'a> {
    /// `"rollouts"`.
    pub stage: &'static str,
    /// The digest of the previous round's evaluation key (R0: of the base key).
    pub up: &'a str,
    /// Rollouts per subtask.
    pub per_task: usize,
    /// Successful rollouts kept per subtask.
    pub retain: usize,
    /// Correction mode (`Debug` spelling).
    pub correction: String,
    /// The monitor's thresholds.
    pub monitor: &'a MonitorSettings,
    /// The judge command, if any.
    pub judge: &'a Option<String>,
    /// Episode limit, s.
    pub max_seconds: f64,
    /// Policy image side, px.
    pub policy_image: usize,
    /// Policy steps executed per request.
    pub replan: Option<u64>,
    /// Temporal ensembling's decay, when on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temporal_ensemble: Option<f64>,
    /// Standing aside in corrections, only when on.
    #[serde(skip_serializing_if = "is_false")]
    pub stand_aside: bool,
}

/// New validated demonstrations of a round.
#[derive(Serialize)]
pub struct DemosKey<'a> {
    /// `"demos"`.
    pub stage: &'static str,
    /// As [`RolloutsKey::up`].
    pub up: &'a str,
    /// Demonstrations per subtask.
    pub n: usize,
    /// The collection distribution they are drawn from.
    pub distribution: &'a CollectionDistribution,
    /// Adaptive or static (`None` for R0, which both share).
    pub collection: Option<Collection>,
}

/// The value model of a round and, after R0, its advantage labels.
#[derive(Serialize)]
pub struct ValueKey<'a> {
    /// `"value"`.
    pub stage: &'static str,
    /// Digest of the round's upstream, its demonstrations' key and the datasets.
    pub up: &'a str,
    /// Epochs.
    pub epochs: u32,
    /// Digest of the weights it starts from (the previous round's value model).
    pub init: Option<&'a str>,
    /// Advantage threshold (`Debug` spelling).
    pub threshold: String,
    /// Corrections labelled positive, the frames before them negative.
    pub interventions: bool,
    /// The network.
    pub net: NetKey<'a>,
    /// Whether labels are written (only `false` is written: R0 keeps its data unlabelled).
    #[serde(skip_serializing_if = "is_true")]
    pub labels: bool,
}

/// The policy of a round.
#[derive(Serialize)]
pub struct PolicyKey<'a> {
    /// `"policy"`.
    pub stage: &'static str,
    /// The digest of the value key (or of the value stage's upstream without one).
    pub up: &'a str,
    /// Epochs.
    pub epochs: u32,
    /// The network.
    pub net: NetKey<'a>,
}

/// The autonomous evaluation of a round's checkpoint, keyed on its weights: a
/// retrained, bit-identical checkpoint keeps its evaluation.
#[derive(Serialize)]
pub struct EvalKey<'a> {
    /// `"eval"`.
    pub stage: &'static str,
    /// Digest of the checkpoint's weights.
    pub weights: &'a str,
    /// Episodes per subtask.
    pub episodes: u32,
    /// Episode limit, s.
    pub max_seconds: f64,
    /// Policy image side, px.
    pub policy_image: usize,
    /// Policy steps executed per request.
    pub replan: Option<u64>,
    /// The positive condition also in the prompt as text.
    pub advantage_text: bool,
    /// Temporal ensembling's decay, when on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temporal_ensemble: Option<f64>,
}

impl<'a> EvalKey<'a> {
    /// The evaluation of the weights with digest `weights` under `rollout`'s settings.
    pub fn new(weights: &'a str, episodes: u32, max_seconds: f64, rollout: &RolloutOptions) -> Self {
        EvalKey {
            stage: "eval",
            weights,
            episodes,
            max_seconds,
            policy_image: rollout.image_size,
            replan: rollout.replan_steps,
            advantage_text: rollout.advantage_text,
            temporal_ensemble: rollout.temporal_ensemble,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rounds::stage::digest;

    #[test]
    fn the_default_station_keeps_the_keys_and_another_changes_them() {
        let default = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap();
        let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-twin/stations/cobot_magic.toml");
        assert_eq!(station_key(&default).unwrap(), None);
        assert_eq!(station_key(&sim_twin::Station::load(&shipped).unwrap()).unwrap(), None);
        let mut moved = default.clone();
        moved.mounts[0].translation.y += 0.05;
        let mut home = default.clone();
        home.home.0[1] = 0.3;
        let (a, b) = (station_key(&moved).unwrap(), station_key(&home).unwrap());
        assert!(a.is_some() && b.is_some() && a != b);
    }

    fn options() -> TrainOptions {
        TrainOptions {
            datasets: Vec::new(),
            out: Default::default(),
            init: None,
            resume: false,
            epochs: 6,
            stop_after: None,
            batch: 64,
            lr: 1e-3,
            seed: 0,
            image_size: 48,
            cameras: vec!["cam_high".into()],
            keypoints: 32,
            per_camera: false,
            keypoint_gain: 1.0,
            state_noise: 0.0,
            gripper_weight: 5.0,
            hidden: 256,
            horizon: 50,
            stride: 4,
            shift_px: 3,
            shift_cameras: ShiftCameras::All,
            time_input: false,
            lr_schedule: learner::augment::LrSchedule::Cosine,
            delta_actions: false,
            threads: 1,
            per_task: None,
            kind: learner::checkpoint::ModelKind::Policy,
            value_horizon: 0,
            object_head: false,
            head_keypoints: true,
            object_weight: 1.0,
            arm: "piper".into(),
            teacher_poses: false,
            pose_noise: 0.0,
            object_encoder_epochs: 0,
        }
    }

    /// The typed keys give the JSON (and so the digests) of the keys that runs made
    /// before them wrote with `json!`, so their stages stay valid.
    #[test]
    fn typed_keys_keep_the_digests_of_the_json_keys_before_them() {
        let t = options();
        let net = serde_json::to_value(NetKey::of(&t)).unwrap();
        let before = serde_json::json!({
            "lr": t.lr, "batch": t.batch, "seed": t.seed, "image": t.image_size, "cameras": t.cameras,
            "keypoints": t.keypoints, "hidden": t.hidden, "horizon": t.horizon, "stride": t.stride,
            "shift_px": t.shift_px, "time_input": t.time_input, "lr_schedule": t.lr_schedule,
            "value_horizon": t.value_horizon, "per_task": t.per_task, "gripper_weight": 5.0,
        });
        assert_eq!(net, before);
        let policy = PolicyKey { stage: "policy", up: "0123", epochs: 6, net: NetKey::of(&t) };
        let before_policy = serde_json::json!({"stage": "policy", "up": "0123", "epochs": 6, "net": before});
        assert_eq!(digest(&policy), digest(&before_policy));
        let rollout = RolloutOptions { replan_steps: Some(10), temporal_ensemble: Some(0.01), ..Default::default() };
        let eval = EvalKey::new("abcd", 10, 20.0, &rollout);
        let before_eval = serde_json::json!({"stage": "eval", "weights": "abcd", "episodes": 10,
            "max_seconds": 20.0, "policy_image": 224, "replan": 10, "advantage_text": false,
            "temporal_ensemble": 0.01});
        assert_eq!(digest(&eval), digest(&before_eval));
        let off = RolloutOptions { temporal_ensemble: None, ..rollout };
        assert!(serde_json::to_value(EvalKey::new("abcd", 10, 20.0, &off)).unwrap().get("temporal_ensemble").is_none());
    }
}
