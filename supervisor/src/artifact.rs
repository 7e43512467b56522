//! Validators that look at the artifact itself, not at a manifest: a dataset opens,
//! every frame checks and it holds the expected episodes; a checkpoint loads, trained
//! every epoch asked for, and answers a probe observation with a finite chunk; a report
//! parses and has every subtask with its trials; a scene check covers every subtask and
//! each made demonstrations. A skill completes only when its job exited 0 and every
//! output it requires passes.

use std::path::Path;

use policy_bridge::protocol::{ImageView, ObservationView};
use serde::{Deserialize, Serialize};

/// What a required output must be.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Artifact {
    /// `scene check`'s report over exactly these subtasks, every one of which made a
    /// demonstration.
    SceneCheck {
        /// The subtasks.
        tasks: Vec<String>,
    },
    /// `scene config`'s record: every one of these subtasks with its arm, and reset
    /// groups whose ranges are finite and ordered.
    SceneConfig {
        /// The subtasks.
        tasks: Vec<String>,
    },
    /// `scene grasps`' record: every one of these subtasks with at least one grasp that
    /// passed screening.
    Grasps {
        /// The subtasks.
        tasks: Vec<String>,
    },
    /// `scene capture`'s folder: `cameras.json` and every view it lists, each a PNG that
    /// decodes whole at `size` x `size` px.
    Capture {
        /// Side of the views, px.
        size: u32,
    },
    /// A LeRobot v3.0 dataset with this many committed episodes, every frame valid.
    Dataset {
        /// Episodes.
        episodes: u64,
    },
    /// A built-in checkpoint that trained this many epochs over this many tasks.
    Checkpoint {
        /// Epochs.
        epochs: u32,
        /// Tasks of its instruction vocabulary.
        tasks: usize,
    },
    /// A lab's own checkpoint (an external trainer's): its job served it (or loaded it as
    /// the built-in policy) and it answered a probe observation ([`crate::probe`]), and
    /// it is the checkpoint that answered (its fingerprint is the probe record's).
    ExternalCheckpoint,
    /// A `rollouts` folder: `per_task` records of each subtask in `rollouts.jsonl`, a
    /// summary that agrees, and the kept episodes' dataset holding what it says, its
    /// cameras `image_size` px square (the demonstrations' size).
    Rollouts {
        /// The subtasks.
        tasks: Vec<String>,
        /// Rollouts per subtask.
        per_task: u32,
        /// Side of the kept episodes' camera images, px.
        image_size: u32,
    },
    /// `attribute`'s collection distribution: a mixture weight in [0, 1] and weak regions
    /// of positive weight.
    Distribution,
    /// The accumulated dataset: every episode of these input datasets, once.
    Accumulated {
        /// The datasets merged, in order.
        inputs: Vec<std::path::PathBuf>,
    },
    /// A value model (`train --value`) that trained this many epochs over this many
    /// tasks and loads.
    ValueModel {
        /// Epochs.
        epochs: u32,
        /// Tasks of its instruction vocabulary.
        tasks: usize,
    },
    /// A labelled copy of `source`: every one of its episodes, every frame valid, with
    /// the advantage column.
    Annotated {
        /// The dataset labelled.
        source: std::path::PathBuf,
    },
    /// An evaluation report with `episodes` trials of each of these subtasks.
    Report {
        /// The subtasks.
        tasks: Vec<String>,
        /// Trials per subtask.
        episodes: u32,
    },
    /// `report rounds`' comparison: R0 and `rounds` rounds, each with every subtask, and
    /// (when `paired`) the static baseline against the RSI loop at every round's budget.
    Rounds {
        /// The subtasks.
        tasks: Vec<String>,
        /// Rounds after R0.
        rounds: u32,
        /// Whether the static baseline ran beside the loop.
        paired: bool,
    },
}

impl Artifact {
    /// The artifact's type, for messages.
    pub fn type_name(&self) -> &'static str {
        match self {
            Artifact::SceneCheck { .. } => "scene check",
            Artifact::SceneConfig { .. } => "scene configuration",
            Artifact::Grasps { .. } => "grasp record",
            Artifact::Capture { .. } => "camera capture",
            Artifact::Dataset { .. } => "dataset",
            Artifact::Checkpoint { .. } => "checkpoint",
            Artifact::ExternalCheckpoint => "external checkpoint",
            Artifact::Report { .. } => "report",
            Artifact::Rounds { .. } => "rounds report",
            Artifact::Rollouts { .. } => "rollouts",
            Artifact::Distribution => "collection distribution",
            Artifact::Accumulated { .. } => "accumulated dataset",
            Artifact::ValueModel { .. } => "value model",
            Artifact::Annotated { .. } => "annotated dataset",
        }
    }

    /// Checks the artifact at `path`: `Ok(())`, or why it is not what the skill must
    /// produce (a sentence naming the file and what is wrong).
    pub fn validate(&self, path: &Path) -> Result<(), String> {
        if !path.exists() {
            return Err(format!("{} does not exist", path.display()));
        }
        match self {
            Artifact::SceneCheck { tasks } => scene_check(path, tasks),
            Artifact::SceneConfig { tasks } => scene_config(path, tasks),
            Artifact::Grasps { tasks } => grasps(path, tasks),
            Artifact::Capture { size } => capture(path, *size),
            Artifact::Dataset { episodes } => dataset(path, *episodes),
            Artifact::Checkpoint { epochs, tasks } => checkpoint(path, *epochs, *tasks),
            Artifact::ExternalCheckpoint => external_checkpoint(path),
            Artifact::Report { tasks, episodes } => report(path, tasks, *episodes),
            Artifact::Rounds { tasks, rounds, paired } => rounds_report(path, tasks, *rounds, *paired),
            Artifact::Rollouts { tasks, per_task, image_size } => rollouts(path, tasks, *per_task, *image_size),
            Artifact::Distribution => distribution(path),
            Artifact::Accumulated { inputs } => accumulated(path, inputs),
            Artifact::ValueModel { epochs, tasks } => value_model(path, *epochs, *tasks),
            Artifact::Annotated { source } => annotated(path, source),
        }
    }
}

/// What `embodirsi scene check --report` writes (the fields read here).
#[derive(Deserialize)]
struct SceneCheckReport {
    subtasks: Vec<SubtaskCheck>,
}

#[derive(Deserialize)]
struct SubtaskCheck {
    task: String,
    accepted: usize,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

fn scene_check(path: &Path, tasks: &[String]) -> Result<(), String> {
    let report: SceneCheckReport = read_json(path)?;
    for task in tasks {
        match report.subtasks.iter().find(|s| &s.task == task) {
            None => return Err(format!("{}: no check of subtask {task}", path.display())),
            Some(s) if s.accepted == 0 => {
                return Err(format!("{}: subtask {task} made no demonstration", path.display()));
            }
            Some(_) => {}
        }
    }
    Ok(())
}

fn dataset(path: &Path, episodes: u64) -> Result<(), String> {
    let data = record::lerobot::Dataset::open(path).map_err(|e| e.to_string())?;
    if data.info.total_episodes != episodes {
        return Err(format!("{}: {} episodes, the skill makes {episodes}", path.display(), data.info.total_episodes));
    }
    data.validate().map_err(|e| e.to_string())?;
    Ok(())
}

fn checkpoint(path: &Path, epochs: u32, tasks: usize) -> Result<(), String> {
    let config =
        learner::checkpoint::CheckpointPaths { dir: path.into() }.read_config().map_err(|e| format!("{e:#}"))?;
    if config.history.len() != epochs as usize {
        return Err(format!("{}: trained {} of {epochs} epochs", path.display(), config.history.len()));
    }
    if config.tasks.len() != tasks {
        return Err(format!("{}: {} tasks, the workflow has {tasks}", path.display(), config.tasks.len()));
    }
    let mut policy = learner::model::BuiltinPolicy::load(path).map_err(|e| format!("{e:#}"))?;
    probe(&mut policy).map(|_| ()).map_err(|e| format!("{}: the probe observation: {e}", path.display()))
}

/// An external trainer's checkpoint: probed by its job ([`crate::probe`]) and unchanged since.
fn external_checkpoint(path: &Path) -> Result<(), String> {
    crate::probe::validate(path, &crate::probe::record_path(path))
}

/// Asks the policy for one chunk on a mid-grey observation at the zero joint state, for
/// its first task, and checks that the chunk is the checkpoint's horizon of finite steps
/// (returned).
pub(crate) fn probe(policy: &mut learner::model::BuiltinPolicy) -> Result<usize, String> {
    let config = &policy.model().config;
    let (side, horizon) = (config.shape.image_size, config.shape.horizon);
    let cameras = config.cameras.clone();
    let prompt = config.tasks.first().cloned().ok_or("no task")?;
    let grey = vec![128u8; side * side * 3];
    let images = cameras.iter().map(|c| (c.as_str(), ImageView { height: side, width: side, rgb: &grey })).collect();
    let obs = ObservationView {
        state: [0.0; learner::checkpoint::ROBOT_DOF],
        images,
        prompt: &prompt,
        advantage: Some(true),
        episode: 0,
        step: 0,
        timestamp_ns: 0,
    };
    let chunk = policy.chunk(&obs).map_err(|e| format!("{e:#}"))?;
    if chunk.len() != horizon {
        return Err(format!("{} steps, the checkpoint's horizon is {horizon}", chunk.len()));
    }
    if chunk.iter().flatten().any(|v| !v.is_finite()) {
        return Err("a non-finite action".into());
    }
    Ok(horizon)
}

fn report(path: &Path, tasks: &[String], episodes: u32) -> Result<(), String> {
    let report: record::evaluation::EvaluationReport = read_json(path)?;
    for task in tasks {
        match report.tasks.iter().find(|t| &t.task == task) {
            None => return Err(format!("{}: no result for subtask {task}", path.display())),
            Some(t) if t.trials != episodes => {
                return Err(format!("{}: {task} has {} trials, the skill runs {episodes}", path.display(), t.trials));
            }
            Some(_) => {}
        }
    }
    Ok(())
}

/// `scene config`'s record (the fields read here).
#[derive(Deserialize)]
struct SceneConfigRecord {
    tasks: Vec<TaskConfigRecord>,
    reset_groups: Vec<ResetGroupRecord>,
}

#[derive(Deserialize)]
struct TaskConfigRecord {
    task: String,
    arm: String,
}

#[derive(Deserialize)]
struct ResetGroupRecord {
    name: String,
    x: [f64; 2],
    y: [f64; 2],
    yaw: [f64; 2],
}

fn scene_config(path: &Path, tasks: &[String]) -> Result<(), String> {
    let record: SceneConfigRecord = read_json(path)?;
    for task in tasks {
        match record.tasks.iter().find(|t| &t.task == task) {
            None => return Err(format!("{}: no configuration of subtask {task}", path.display())),
            Some(t) if t.arm != "left" && t.arm != "right" => {
                return Err(format!("{}: {task}'s arm {:?} is neither left nor right", path.display(), t.arm));
            }
            Some(_) => {}
        }
    }
    for g in &record.reset_groups {
        for (axis, [lo, hi]) in [("x", g.x), ("y", g.y), ("yaw", g.yaw)] {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(format!(
                    "{}: reset group {}'s {axis} range [{lo}, {hi}] is not one",
                    path.display(),
                    g.name
                ));
            }
        }
    }
    Ok(())
}

/// `scene grasps`' record (the fields read here).
#[derive(Deserialize)]
struct GraspsRecord {
    tasks: Vec<TaskGraspsRecord>,
}

#[derive(Deserialize)]
struct TaskGraspsRecord {
    task: String,
    passed: Vec<serde_json::Value>,
}

fn grasps(path: &Path, tasks: &[String]) -> Result<(), String> {
    let record: GraspsRecord = read_json(path)?;
    for task in tasks {
        match record.tasks.iter().find(|t| &t.task == task) {
            None => return Err(format!("{}: no grasps of subtask {task}", path.display())),
            Some(t) if t.passed.is_empty() => return Err(format!("{}: no grasp of {task} passed", path.display())),
            Some(_) => {}
        }
    }
    Ok(())
}

/// `scene capture`'s cameras.json (the fields read here).
#[derive(Deserialize)]
struct CaptureRecord {
    cameras: Vec<CameraRecord>,
}

#[derive(Deserialize)]
struct CameraRecord {
    camera: String,
    file: std::path::PathBuf,
}

fn capture(dir: &Path, size: u32) -> Result<(), String> {
    let record: CaptureRecord = read_json(&dir.join("cameras.json"))?;
    if record.cameras.is_empty() {
        return Err(format!("{}: no camera", dir.display()));
    }
    for c in &record.cameras {
        if c.file.is_absolute() || c.file.components().count() != 1 {
            return Err(format!("{}: {}'s file {} is not in the folder", dir.display(), c.camera, c.file.display()));
        }
        let path = dir.join(&c.file);
        let bad = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
        let file = std::fs::File::open(&path).map_err(|e| bad(&e))?;
        let mut reader = png::Decoder::new(std::io::BufReader::new(file)).read_info().map_err(|e| bad(&e))?;
        let (w, h) = (reader.info().width, reader.info().height);
        if (w, h) != (size, size) {
            return Err(format!("{}: {w} x {h} px, the skill renders {size} x {size}", path.display()));
        }
        let mut pixels = vec![0; reader.output_buffer_size().ok_or_else(|| bad(&"an image too large"))?];
        reader.next_frame(&mut pixels).map_err(|e| bad(&e))?;
    }
    Ok(())
}

/// `report rounds`' report.json (the fields read here).
#[derive(Deserialize)]
struct RoundsReport {
    reports: Vec<RoundsOfScene>,
    comparisons: Vec<serde_json::Value>,
}

#[derive(Deserialize)]
struct RoundsOfScene {
    rounds: Vec<RoundEvaluation>,
}

#[derive(Deserialize)]
struct RoundEvaluation {
    evaluation: record::evaluation::EvaluationReport,
}

fn rounds_report(path: &Path, tasks: &[String], rounds: u32, paired: bool) -> Result<(), String> {
    let report: RoundsReport = read_json(path)?;
    let [scene] = &report.reports[..] else {
        return Err(format!("{}: {} scenes, the workflow has one", path.display(), report.reports.len()));
    };
    if scene.rounds.len() != rounds as usize + 1 {
        return Err(format!("{}: {} rounds, the workflow has R0 and {rounds}", path.display(), scene.rounds.len()));
    }
    for (k, round) in scene.rounds.iter().enumerate() {
        if let Some(task) = tasks.iter().find(|t| !round.evaluation.tasks.iter().any(|r| &r.task == *t)) {
            return Err(format!("{}: R{k} has no result for subtask {task}", path.display()));
        }
    }
    let expected = if paired { rounds as usize } else { 0 };
    if report.comparisons.len() != expected {
        let n = report.comparisons.len();
        return Err(format!(
            "{}: {n} static-against-adaptive comparisons, the workflow makes {expected}",
            path.display()
        ));
    }
    Ok(())
}

/// `summary.json` of a `rollouts` folder (the fields read here).
#[derive(Deserialize)]
struct RolloutSummary {
    tasks: Vec<RolloutTask>,
}

#[derive(Deserialize)]
struct RolloutTask {
    task: String,
    rollouts: u64,
    retained: u64,
}

/// One line of `rollouts.jsonl` (the field read here).
#[derive(Deserialize)]
struct RolloutLine {
    task: String,
}

fn rollouts(dir: &Path, tasks: &[String], per_task: u32, image_size: u32) -> Result<(), String> {
    let summary: RolloutSummary = read_json(&dir.join("summary.json"))?;
    let log = dir.join("rollouts.jsonl");
    let text = std::fs::read_to_string(&log).map_err(|e| format!("{}: {e}", log.display()))?;
    let mut counted: std::collections::BTreeMap<String, u64> = Default::default();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let r: RolloutLine =
            serde_json::from_str(line).map_err(|e| format!("{} line {}: {e}", log.display(), i + 1))?;
        *counted.entry(r.task).or_default() += 1;
    }
    for task in tasks {
        let logged = counted.get(task).copied().unwrap_or(0);
        let summed = summary.tasks.iter().find(|t| &t.task == task).map(|t| t.rollouts);
        if logged != u64::from(per_task) || summed != Some(logged) {
            return Err(format!(
                "{}: {task} has {logged} rollout records (the summary says {summed:?}), the skill runs {per_task}",
                dir.display()
            ));
        }
    }
    let kept: u64 = summary.tasks.iter().map(|t| t.retained).sum();
    dataset(&dir.join("data"), kept)?;
    // The round's data merges them with the demonstrations: their cameras' size.
    let data = record::lerobot::Dataset::open(&dir.join("data")).map_err(|e| e.to_string())?;
    let side = image_size as usize;
    if let Some((camera, h, w)) = data.cameras().into_iter().find(|(_, h, w)| (*h, *w) != (side, side)) {
        return Err(format!(
            "{}: {camera} is {w} x {h} px, the demonstrations it merges with {side} x {side}",
            dir.join("data").display()
        ));
    }
    Ok(())
}

fn distribution(path: &Path) -> Result<(), String> {
    #[derive(Deserialize)]
    struct Region {
        weight: f64,
    }
    #[derive(Deserialize)]
    struct Distribution {
        alpha: f64,
        hard: std::collections::BTreeMap<String, Vec<Region>>,
    }
    let d: Distribution = read_json(path)?;
    if !(0.0..=1.0).contains(&d.alpha) {
        return Err(format!("{}: alpha {} is not a weight in [0, 1]", path.display(), d.alpha));
    }
    if let Some((task, _)) = d.hard.iter().find(|(_, r)| r.iter().any(|r| !(r.weight.is_finite() && r.weight > 0.0))) {
        return Err(format!("{}: a weak region of {task} has no positive weight", path.display()));
    }
    Ok(())
}

fn accumulated(path: &Path, inputs: &[std::path::PathBuf]) -> Result<(), String> {
    let mut episodes = 0;
    for input in inputs {
        let d = record::lerobot::Dataset::open(input).map_err(|e| format!("its input {e}"))?;
        episodes += d.info.total_episodes;
    }
    dataset(path, episodes)
}

fn value_model(path: &Path, epochs: u32, tasks: usize) -> Result<(), String> {
    let config =
        learner::checkpoint::CheckpointPaths { dir: path.into() }.read_config().map_err(|e| format!("{e:#}"))?;
    if config.kind != learner::checkpoint::ModelKind::Value {
        return Err(format!("{}: a {:?} checkpoint, not a value model", path.display(), config.kind));
    }
    if config.history.len() != epochs as usize || config.tasks.len() != tasks {
        return Err(format!(
            "{}: trained {} of {epochs} epochs over {} of {tasks} tasks",
            path.display(),
            config.history.len(),
            config.tasks.len()
        ));
    }
    learner::model::Model::load(path).map(drop).map_err(|e| format!("{}: {e:#}", path.display()))
}

fn annotated(path: &Path, source: &Path) -> Result<(), String> {
    let episodes = record::lerobot::Dataset::open(source).map_err(|e| format!("its source {e}"))?.info.total_episodes;
    dataset(path, episodes)?;
    let data = record::lerobot::Dataset::open(path).map_err(|e| e.to_string())?;
    match data.info.feature(record::lerobot::ADVANTAGE) {
        Some(_) => Ok(()),
        None => Err(format!("{}: no {} column", path.display(), record::lerobot::ADVANTAGE)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_or_malformed_artifact_is_invalid_and_says_why() {
        let dir = tempfile::tempdir().unwrap();
        let gone = Artifact::Dataset { episodes: 2 }.validate(&dir.path().join("none")).unwrap_err();
        assert!(gone.contains("does not exist"), "{gone}");
        let check = dir.path().join("check.json");
        std::fs::write(&check, r#"{"subtasks":[{"task":"S3-1","accepted":2},{"task":"S3-2","accepted":0}]}"#).unwrap();
        let one = Artifact::SceneCheck { tasks: vec!["S3-1".into()] };
        assert_eq!(one.validate(&check), Ok(()));
        let both = Artifact::SceneCheck { tasks: vec!["S3-1".into(), "S3-2".into()] };
        assert!(both.validate(&check).unwrap_err().contains("S3-2 made no demonstration"));
        std::fs::write(&check, "{").unwrap();
        assert!(one.validate(&check).is_err());
        let not_a_checkpoint = Artifact::Checkpoint { epochs: 1, tasks: 1 }.validate(dir.path()).unwrap_err();
        assert!(not_a_checkpoint.contains("policy.json"), "{not_a_checkpoint}");
    }
}

#[cfg(test)]
mod scene_setup_tests {
    use super::*;

    #[test]
    fn the_scene_setup_records_are_checked_for_every_subtask_and_a_whole_view() {
        let dir = tempfile::tempdir().unwrap();
        let tasks = vec!["S3-1".to_string(), "S3-2".to_string()];
        let config = dir.path().join("config.json");
        let group = |x: &str| format!(r#"{{"name":"g","members":["a"],"x":{x},"y":[0,0],"yaw":[0,0]}}"#);
        let write_config = |x: &str| {
            let t = r#"[{"task":"S3-1","arm":"left"},{"task":"S3-2","arm":"right"}]"#;
            std::fs::write(&config, format!(r#"{{"tasks":{t},"reset_groups":[{}]}}"#, group(x))).unwrap();
        };
        write_config("[-0.03,0.03]");
        assert_eq!(Artifact::SceneConfig { tasks: tasks.clone() }.validate(&config), Ok(()));
        write_config("[0.03,-0.03]");
        let why = Artifact::SceneConfig { tasks: tasks.clone() }.validate(&config).unwrap_err();
        assert!(why.contains("reset group g's x range"), "{why}");

        let grasps = dir.path().join("grasp.json");
        std::fs::write(&grasps, r#"{"tasks":[{"task":"S3-1","passed":[{}]},{"task":"S3-2","passed":[]}]}"#).unwrap();
        assert_eq!(Artifact::Grasps { tasks: tasks[..1].to_vec() }.validate(&grasps), Ok(()));
        let why = Artifact::Grasps { tasks: tasks.clone() }.validate(&grasps).unwrap_err();
        assert!(why.contains("no grasp of S3-2 passed"), "{why}");

        let views = dir.path().join("views");
        std::fs::create_dir(&views).unwrap();
        let png_of = |side: u32| {
            let mut bytes = Vec::new();
            let mut enc = png::Encoder::new(&mut bytes, side, side);
            enc.set_color(png::ColorType::Rgb);
            let mut w = enc.write_header().unwrap();
            w.write_image_data(&vec![128; (side * side * 3) as usize]).unwrap();
            w.finish().unwrap();
            bytes
        };
        std::fs::write(views.join("cameras.json"), r#"{"cameras":[{"camera":"cam_high","file":"cam_high.png"}]}"#)
            .unwrap();
        let image = png_of(32);
        std::fs::write(views.join("cam_high.png"), &image).unwrap();
        assert_eq!(Artifact::Capture { size: 32 }.validate(&views), Ok(()));
        assert!(Artifact::Capture { size: 64 }.validate(&views).unwrap_err().contains("32 x 32 px"));
        std::fs::write(views.join("cam_high.png"), &image[..image.len() - 20]).unwrap();
        assert!(Artifact::Capture { size: 32 }.validate(&views).is_err(), "a truncated view passed");
        std::fs::write(views.join("cameras.json"), r#"{"cameras":[{"camera":"cam_high","file":"../x.png"}]}"#).unwrap();
        assert!(Artifact::Capture { size: 32 }.validate(&views).unwrap_err().contains("not in the folder"));
    }
}
