//! A two-task synthetic dataset small enough to train the built-in policy on in
//! seconds: 16 px images whose bright square moves with the task and the time, and
//! actions that differ in sign and shape between the tasks (something to learn).

use std::path::{Path, PathBuf};

use control::Source;
use learner::checkpoint::ModelKind;
use learner::train::TrainOptions;
use record::lerobot::{DatasetSpec, DatasetWriter};
use record::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};

/// The two tasks' instructions.
pub const TASKS: [&str; 2] = ["Put the pencil case in the metal box.", "Place the soda bottle on the shelf."];
/// Image side, px.
pub const SIDE: usize = 16;

/// An image with a bright square whose place depends on the task and the time.
pub fn image(task: usize, i: usize) -> CameraImage {
    let mut rgb = vec![30u8; SIDE * SIDE * 3];
    let (cx, cy) = (3 + (i / 8 + 5 * task) % 10, 4 + task * 6);
    for y in cy..cy + 3 {
        for x in cx..cx + 3 {
            let p = (y * SIDE + x) * 3;
            rgb[p..p + 3].copy_from_slice(&[220, 200 - 150 * task as u8, 40]);
        }
    }
    CameraImage::from_rgb(SIDE, SIDE, rgb)
}

/// Two tasks whose actions differ in sign and shape: something to learn.
pub fn episode(task: usize, n: usize) -> Vec<RecordedFrame> {
    (0..n)
        .map(|i| {
            let t = i as f32 / n as f32;
            let sign = if task == 0 { 1.0 } else { -1.0 };
            let state: [f32; 14] = std::array::from_fn(|j| sign * 0.4 * (t * 3.0 + j as f32 * 0.3).sin());
            let action: [f32; 14] = std::array::from_fn(|j| sign * 0.4 * ((t + 0.02) * 3.0 + j as f32 * 0.3).sin());
            RecordedFrame {
                state,
                velocity: [0.0; 14],
                effort: [0.0; 14],
                action,
                source: Source::Policy,
                intervention: false,
                recovery: false,
                limited: false,
                advantage: None,
                images: vec![image(task, i); 3],
                privileged_object_poses: Vec::new(),
            }
        })
        .collect()
}

/// Writes the dataset (one 80-frame episode per task, three cameras) at `root`.
pub fn tiny_dataset(root: &Path) {
    write_tiny(root, |_, _| {});
}

/// [`tiny_dataset`], each episode's frames first passed to `edit(task, frames)` (to hand
/// some to a correction, say).
pub fn write_tiny(root: &Path, mut edit: impl FnMut(usize, &mut Vec<RecordedFrame>)) {
    let mut w = DatasetWriter::create(root, tiny_spec(Vec::new())).unwrap();
    for (k, task) in TASKS.iter().enumerate() {
        let meta = tiny_meta(task, k as u64, format!("tiny-{k}"));
        let mut frames = episode(k, 80);
        edit(k, &mut frames);
        w.write_episode(&meta, &frames).unwrap();
    }
    w.flush().unwrap();
}

/// The tiny dataset's spec (three 16 px cameras, 50 Hz), with `privileged_objects` in
/// its privileged pose column (none: no column).
pub fn tiny_spec(privileged_objects: Vec<String>) -> DatasetSpec {
    DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: ["cam_high", "cam_left_wrist", "cam_right_wrist"]
            .iter()
            .map(|c| (c.to_string(), SIDE, SIDE))
            .collect(),
        video: false,
        advantage: false,
        camera_timing: false,
        privileged_objects,
    }
}

/// A successful S3 demonstration of `task` with reset seed `seed`, stored as `id`.
pub fn tiny_meta(task: &str, seed: u64, id: String) -> EpisodeMeta {
    EpisodeMeta {
        task: task.to_string(),
        scene: "s3_household".into(),
        config_id: format!("seed-{seed}"),
        seed,
        round: 0,
        data_source: DataSource::Demo,
        success: Some(true),
        episode_id: id,
        reset: Default::default(),
        events: Vec::new(),
    }
}

/// Training settings for the tiny dataset at `data` into `out`: 8 px input, one camera,
/// a small head, `epochs` epochs.
pub fn train_options(data: &Path, out: PathBuf, epochs: u32) -> TrainOptions {
    TrainOptions {
        datasets: vec![data.to_path_buf()],
        out,
        init: None,
        resume: false,
        epochs,
        stop_after: None,
        batch: 16,
        lr: 2e-3,
        seed: 7,
        image_size: 8,
        cameras: vec!["cam_high".into()],
        keypoints: 8,
        per_camera: false,
        keypoint_gain: 1.0,
        state_noise: 0.0,
        gripper_weight: 1.0,
        hidden: 64,
        horizon: 10,
        stride: 2,
        shift_px: 1,
        shift_cameras: learner::augment::ShiftCameras::All,
        time_input: false,
        lr_schedule: learner::augment::LrSchedule::Cosine,
        delta_actions: false,
        threads: 1,
        per_task: None,
        kind: ModelKind::Policy,
        value_horizon: 0,
        object_head: false,
        head_keypoints: true,
        action_keypoints: 0,
        object_weight: 1.0,
        arm: "piper".into(),
        teacher_poses: false,
        pose_noise: 0.0,
        object_encoder_epochs: 0,
        every_task_labels: false,
    }
}

/// A checkpoint trained one epoch on the tiny dataset (written to `dir/data`), in
/// `dir/ckpt`: a real policy to drive commands with, in seconds.
pub fn tiny_checkpoint(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    tiny_dataset(&data);
    let ckpt = dir.join("ckpt");
    if let Err(e) = learner::train::train(&train_options(&data, ckpt.clone(), 1)) {
        panic!("training the tiny checkpoint: {e:#}");
    }
    ckpt
}
