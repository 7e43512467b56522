//! The built-in policy: training on a tiny dataset lowers the loss, checkpoints round
//! trip (and resume exactly), a checkpoint for another action dimension is refused with
//! a clear error, and the policy serves through the bridge.

use std::path::{Path, PathBuf};

use control::Source;
use learner::checkpoint::{CheckpointPaths, ModelKind};
use learner::model::{BuiltinPolicy, Model, SampleInput};
use learner::train::{TrainOptions, train};
use policy_bridge::protocol::{ImageView, ObservationView};
use record::lerobot::{DatasetSpec, DatasetWriter};
use record::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};

const TASKS: [&str; 2] = ["Put the pencil case in the metal box.", "Place the soda bottle on the shelf."];
const SIDE: usize = 16;

/// An image with a bright square whose place depends on the task and the time.
fn image(task: usize, i: usize) -> CameraImage {
    let mut rgb = vec![30u8; SIDE * SIDE * 3];
    let (cx, cy) = (3 + (i / 8 + 5 * task) % 10, 4 + task * 6);
    for y in cy..cy + 3 {
        for x in cx..cx + 3 {
            let p = (y * SIDE + x) * 3;
            rgb[p..p + 3].copy_from_slice(&[220, 200 - 150 * task as u8, 40]);
        }
    }
    CameraImage { width: SIDE, height: SIDE, rgb }
}

/// Two tasks whose actions differ in sign and shape: something to learn.
fn episode(task: usize, n: usize) -> Vec<RecordedFrame> {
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
            }
        })
        .collect()
}

fn tiny_dataset(root: &Path) {
    let spec = DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: ["cam_high", "cam_left_wrist", "cam_right_wrist"]
            .iter()
            .map(|c| (c.to_string(), SIDE, SIDE))
            .collect(),
        video: false,
        advantage: false,
    };
    let mut w = DatasetWriter::create(root, spec).unwrap();
    for (k, task) in TASKS.iter().enumerate() {
        let meta = EpisodeMeta {
            task: task.to_string(),
            scene: "s3_household".into(),
            config_id: "seed-0".into(),
            seed: k as u64,
            round: 0,
            data_source: DataSource::Demo,
            success: Some(true),
            episode_id: format!("tiny-{k}"),
            reset: Default::default(),
            events: Vec::new(),
        };
        w.write_episode(&meta, &episode(k, 80)).unwrap();
    }
    w.flush().unwrap();
}

fn options(data: &Path, out: PathBuf, epochs: u32) -> TrainOptions {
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
    }
}

/// Rewrites `ckpt`'s policy.json without the field at `path` (["shape", "time_input"]),
/// as a checkpoint written before the field existed.
fn written_before(ckpt: &Path, path: &[&str]) {
    let file = CheckpointPaths { dir: ckpt.to_path_buf() }.config();
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    let (last, parents) = path.split_last().unwrap();
    let parent = parents.iter().fold(&mut json, |j, k| &mut j[*k]);
    parent.as_object_mut().unwrap().remove(*last).unwrap();
    std::fs::write(&file, json.to_string()).unwrap();
}

fn observation<'a>(img: &'a CameraImage, state: [f32; 14], prompt: &'a str) -> ObservationView<'a> {
    ObservationView {
        state,
        images: vec![("cam_high", ImageView { height: img.height, width: img.width, rgb: &img.rgb })],
        prompt,
        advantage: None,
        episode: 0,
        step: 10,
        timestamp_ns: 0,
    }
}

#[test]
fn training_lowers_the_loss_and_checkpoints_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let report = train(&options(&data, dir.path().join("ckpt"), 15)).unwrap();
    assert_eq!((report.samples, report.tasks, report.epochs), (80, 2, 15));
    let (first, last) = (report.first_loss.unwrap(), report.last_loss.unwrap());
    assert!(last < 0.5 * first, "loss {first} -> {last}");
    for f in ["model.safetensors", "optimizer.safetensors", "policy.json", "loss.png"] {
        assert!(dir.path().join("ckpt").join(f).is_file(), "{f}");
    }
    // Two loads give the same chunk; it has the horizon and the trained task's sign.
    let img = image(0, 10);
    let mut a = BuiltinPolicy::load(&dir.path().join("ckpt")).unwrap();
    let mut b = BuiltinPolicy::load(&dir.path().join("ckpt")).unwrap();
    let state = episode(0, 80)[10].state;
    let ca = a.chunk(&observation(&img, state, TASKS[0])).unwrap();
    assert_eq!(ca, b.chunk(&observation(&img, state, TASKS[0])).unwrap());
    assert_eq!(ca.len(), 10);
    let want = episode(0, 80)[10].action;
    let err: f32 = ca[0].iter().zip(want).map(|(p, w)| (p - w).abs()).sum::<f32>() / 14.0;
    assert!(err < 0.1, "first action off by {err} rad on average");
    // An instruction it never saw is an error, not a guess.
    let e = a.chunk(&observation(&img, state, "Juggle.")).unwrap_err();
    assert!(format!("{e:#}").contains("not one this checkpoint was trained on"), "{e:#}");
}

#[test]
fn the_per_task_budget_counts_across_datasets_in_the_order_given() {
    // Two datasets of one episode per task each: a budget of one per task takes the first
    // dataset's and nothing of the second (rounds accumulate; the earliest fill it).
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    tiny_dataset(&a);
    tiny_dataset(&b);
    let both = |per_task, out: &str| {
        let mut o = options(&a, dir.path().join(out), 1);
        o.datasets.push(b.clone());
        o.per_task = per_task;
        train(&o).unwrap().samples
    };
    assert_eq!(both(None, "all"), 160);
    assert_eq!(both(Some(1), "one"), 80);
    assert_eq!(both(Some(2), "two"), 160);
}

#[test]
fn per_camera_encoders_learn_and_each_sees_only_its_camera() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ckpt = dir.path().join("per-camera");
    let cameras = vec!["cam_high".to_string(), "cam_left_wrist".to_string()];
    let report = train(&TrainOptions { per_camera: true, cameras, ..options(&data, ckpt.clone(), 15) }).unwrap();
    let (first, last) = (report.first_loss.unwrap(), report.last_loss.unwrap());
    assert!(last < 0.5 * first, "loss {first} -> {last}");
    let model = Model::load(&ckpt).unwrap();
    assert!(model.config.shape.per_camera);
    assert_eq!(model.config.shape.total_keypoints(), 16);
    // Two samples alike but for the second camera's image: the first camera's keypoints
    // are the same, the second's are not.
    let plane = 3 * 8 * 8;
    let a: Vec<u8> = (0..2 * plane).map(|i| (i * 7 % 251) as u8).collect();
    let mut b = a.clone();
    b[plane..].iter_mut().for_each(|v| *v = 255 - *v);
    let state = [0.1f32; 14];
    let input = |images| SampleInput { images, state: &state, task: 0, advantage: true, time_s: 0.0 };
    let (unfolded, low) = model.encode(&[input(a.as_slice()), input(b.as_slice())]).unwrap();
    let k = model.net.keypoints(&unfolded, 2).unwrap().to_vec2::<f32>().unwrap();
    assert_eq!(low.dims(), &[2, model.config.shape.low_dim()]);
    assert_eq!(k[0][..16], k[1][..16], "camera 0's keypoints moved with camera 1's image");
    assert_ne!(k[0][16..], k[1][16..], "camera 1's keypoints ignore its image");
}

#[test]
fn a_resumed_run_ends_where_an_uninterrupted_one_does() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    train(&options(&data, dir.path().join("straight"), 4)).unwrap();
    // Interrupted after 2 of 4 planned epochs: the learning-rate schedule is the plan's.
    train(&TrainOptions { stop_after: Some(2), ..options(&data, dir.path().join("split"), 4) }).unwrap();
    // Without --resume an existing checkpoint is never overwritten.
    let e = train(&options(&data, dir.path().join("split"), 4)).unwrap_err();
    assert!(format!("{e:#}").contains("--resume"), "{e:#}");
    // A resume continues the checkpoint's own training: asked with other settings it says
    // which, instead of ignoring them.
    let other =
        TrainOptions { resume: true, gripper_weight: 5.0, lr: 1e-3, ..options(&data, dir.path().join("split"), 4) };
    let e = format!("{:#}", train(&other).unwrap_err());
    assert!(e.contains("--gripper-weight 1 (asked: 5)") && e.contains("--lr 0.002 (asked: 0.001)"), "{e}");
    assert!(!e.contains("--seed"), "only what differs is named: {e}");
    let resumed = train(&TrainOptions { resume: true, ..options(&data, dir.path().join("split"), 4) }).unwrap();
    assert_eq!((resumed.epochs, resumed.trained_epochs), (4, 2));
    let straight = Model::load(&dir.path().join("straight")).unwrap();
    let split = Model::load(&dir.path().join("split")).unwrap();
    let losses = |m: &Model| m.config.history.iter().map(|r| r.loss).collect::<Vec<_>>();
    assert_eq!(losses(&straight), losses(&split));
    let weights = |m: &Model| {
        let mut v: Vec<(String, Vec<f32>)> = learner::optim::sorted_vars(&m.vars)
            .into_iter()
            .map(|(k, var)| (k, var.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    };
    assert_eq!(weights(&straight), weights(&split));
}

#[test]
fn a_policy_reads_the_clock_only_when_asked_and_old_checkpoints_keep_theirs() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let img = image(0, 10);
    let state = episode(0, 80)[10].state;
    let at_step = |policy: &mut BuiltinPolicy, step: u64| {
        policy.chunk(&ObservationView { step, ..observation(&img, state, TASKS[0]) }).unwrap()
    };
    for time_input in [false, true] {
        let ckpt = dir.path().join(format!("time-{time_input}"));
        train(&TrainOptions { time_input, ..options(&data, ckpt.clone(), 2) }).unwrap();
        let mut policy = BuiltinPolicy::load(&ckpt).unwrap();
        let (early, late) = (at_step(&mut policy, 10), at_step(&mut policy, 70));
        assert_eq!(early == late, !time_input, "time input {time_input}: the chunk at 0.2 s and at 1.4 s");
        if time_input {
            // Written before the field existed: no `time_input`, and the time was an input.
            written_before(&ckpt, &["shape", "time_input"]);
            let mut old = BuiltinPolicy::load(&ckpt).unwrap();
            assert_eq!(at_step(&mut old, 70), late);
            // Fine-tuning it without the time input is refused with the flag to pass.
            let fine = TrainOptions { init: Some(ckpt.clone()), ..options(&data, dir.path().join("fine"), 1) };
            let e = train(&fine).unwrap_err();
            assert!(format!("{e:#}").contains("pass --time-input"), "{e:#}");
        }
    }
    // A value model always sees the time: progress is a function of it.
    let value = dir.path().join("value");
    train(&TrainOptions { kind: ModelKind::Value, value_horizon: 80, ..options(&data, value.clone(), 1) }).unwrap();
    assert!(Model::load(&value).unwrap().config.shape.time_input);
}

#[test]
fn the_keypoint_gain_scales_the_head_input_and_old_checkpoints_read_one() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ckpt = dir.path().join("gain");
    train(&TrainOptions { keypoint_gain: 4.0, ..options(&data, ckpt.clone(), 2) }).unwrap();
    let img = image(0, 10);
    let state = episode(0, 80)[10].state;
    let chunk = |dir: &Path| BuiltinPolicy::load(dir).unwrap().chunk(&observation(&img, state, TASKS[0])).unwrap();
    let trained = chunk(&ckpt);
    let path = ckpt.join("policy.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(json["shape"]["keypoint_gain"], 4.0);
    // The same weights read with the factor 1 give another chunk: the factor is applied.
    json["shape"]["keypoint_gain"] = 1.0.into();
    std::fs::write(&path, json.to_string()).unwrap();
    let unit = chunk(&ckpt);
    assert_ne!(unit, trained);
    // Written before the field existed: the factor was 1.
    json["shape"].as_object_mut().unwrap().remove("keypoint_gain");
    std::fs::write(&path, json.to_string()).unwrap();
    assert_eq!(chunk(&ckpt), unit);
    // Fine-tuning with another factor is refused with the one to pass.
    json["shape"]["keypoint_gain"] = 4.0.into();
    std::fs::write(&path, json.to_string()).unwrap();
    let fine = TrainOptions { init: Some(ckpt.clone()), ..options(&data, dir.path().join("fine"), 1) };
    let e = train(&fine).unwrap_err();
    assert!(format!("{e:#}").contains("--keypoint-gain 4"), "{e:#}");
}

#[test]
fn state_noise_changes_the_training_and_is_stored() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let (clean, noisy) = (dir.path().join("clean"), dir.path().join("noisy"));
    train(&options(&data, clean.clone(), 1)).unwrap();
    train(&TrainOptions { state_noise: 0.5, ..options(&data, noisy.clone(), 1) }).unwrap();
    let (clean, noisy) = (Model::load(&clean).unwrap(), Model::load(&noisy).unwrap());
    assert_eq!((clean.config.state_noise, noisy.config.state_noise), (0.0, 0.5));
    let weights = |m: &Model| {
        m.vars.data().lock().unwrap()["fc1.weight"].as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    assert_ne!(weights(&clean), weights(&noisy), "the noise did not reach the training");
}

#[test]
fn the_gripper_weight_changes_the_training_is_stored_and_old_checkpoints_read_one() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let (plain, heavy) = (dir.path().join("plain"), dir.path().join("heavy"));
    train(&options(&data, plain.clone(), 1)).unwrap();
    train(&TrainOptions { gripper_weight: 4.0, ..options(&data, heavy.clone(), 1) }).unwrap();
    let weights = |m: &Model| {
        m.vars.data().lock().unwrap()["fc1.weight"].as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    let (p, h) = (Model::load(&plain).unwrap(), Model::load(&heavy).unwrap());
    assert_eq!((p.config.gripper_weight, h.config.gripper_weight), (1.0, 4.0));
    assert_ne!(weights(&p), weights(&h), "the weight did not reach the loss");
    // A checkpoint written before the weight existed trained every joint alike.
    written_before(&plain, &["gripper_weight"]);
    assert_eq!(Model::load(&plain).unwrap().config.gripper_weight, 1.0);
}

#[test]
fn a_delta_action_policy_acts_in_absolute_joint_targets_and_is_stored() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ckpt = dir.path().join("delta");
    let report = train(&TrainOptions { delta_actions: true, ..options(&data, ckpt.clone(), 15) }).unwrap();
    assert!(report.last_loss.unwrap() < 0.5 * report.first_loss.unwrap(), "{report:?}");
    let model = Model::load(&ckpt).unwrap();
    assert!(model.config.delta_actions);
    // Trained on targets relative to the state, it still answers absolute targets: the
    // state goes back on (the relative ones are a few hundredths of a radian here).
    let (img, frames) = (image(0, 10), episode(0, 80));
    let mut policy = BuiltinPolicy::load(&ckpt).unwrap();
    let chunk = policy.chunk(&observation(&img, frames[10].state, TASKS[0])).unwrap();
    let err: f32 = chunk[0].iter().zip(frames[10].action).map(|(p, w)| (p - w).abs()).sum::<f32>() / 14.0;
    assert!(err < 0.1, "first action off by {err} rad on average");
    // A fine-tune keeps its start's choice, and says which.
    let e = train(&TrainOptions { init: Some(ckpt.clone()), ..options(&data, dir.path().join("abs"), 1) }).unwrap_err();
    assert!(format!("{e:#}").contains("delta actions"), "{e:#}");
    // A resume too.
    let e = train(&TrainOptions { resume: true, ..options(&data, ckpt.clone(), 16) }).unwrap_err();
    assert!(format!("{e:#}").contains("--delta-actions true (asked: false)"), "{e:#}");
    // Checkpoints from before the flag predicted absolute targets.
    written_before(&ckpt, &["delta_actions"]);
    assert!(!Model::load(&ckpt).unwrap().config.delta_actions);
}

#[test]
fn a_checkpoint_for_another_action_dimension_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ckpt = dir.path().join("ckpt");
    train(&options(&data, ckpt.clone(), 1)).unwrap();
    let path = ckpt.join("policy.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    json["shape"]["action_dim"] = 7.into();
    std::fs::write(&path, json.to_string()).unwrap();
    let e = BuiltinPolicy::load(&ckpt).err().expect("a 7-dimensional checkpoint must be refused");
    let msg = format!("{e:#}");
    assert!(msg.contains("action dimension is 7") && msg.contains("14"), "{msg}");
    // Not a checkpoint at all: named as such.
    let e = BuiltinPolicy::load(dir.path()).err().unwrap();
    assert!(format!("{e:#}").contains("is not a checkpoint"), "{e:#}");
}

/// `embodirsi serve-policy` answers over the openpi websocket protocol, and `embodirsi
/// eval` drives the twin with it (and with the checkpoint loaded in process) and
/// writes the report.
#[test]
fn the_checkpoint_serves_and_evaluates_in_the_twin() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ckpt = dir.path().join("ckpt");
    train(&options(&data, ckpt.clone(), 1)).unwrap();
    let exe = env!("CARGO_BIN_EXE_embodirsi");
    let mut server = std::process::Command::new(exe)
        .args(["serve-policy", "--transport", "websocket", "--addr", "127.0.0.1:0", "--ckpt"])
        .arg(&ckpt)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(server.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).expect(&line).to_string();
    for (policy, out) in [(url.as_str(), "eval-ws"), (ckpt.to_str().unwrap(), "eval-local")] {
        let status = std::process::Command::new(exe)
            .args(["eval", "--scene", "s3", "--task", "S3-2", "--episodes", "1", "--max-seconds", "1"])
            .args(["--image-size", "32", "--policy", policy, "--out"])
            .arg(dir.path().join(out))
            .status()
            .unwrap();
        assert!(status.success(), "eval with {policy}");
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join(out).join("report.json")).unwrap()).unwrap();
        assert_eq!(report["trials"].as_array().unwrap().len(), 1);
        assert_eq!(report["tasks"][0]["task"], "S3-2");
        let png = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(dir.path().join(out).join("resets.png")).unwrap(),
        ));
        assert_eq!(png.read_info().unwrap().info().width, 300, "one subtask, one panel");
    }
    let _ = server.kill();
    let _ = server.wait();
}

/// V(o_t, l) of every frame (cam_high, at the 8 px the test models use).
fn values_of(model: &Model, frames: &[RecordedFrame], task: usize) -> Vec<f32> {
    let chws: Vec<Vec<u8>> = frames
        .iter()
        .map(|f| {
            let mut chw = vec![0u8; 3 * 8 * 8];
            learner::samples::downsample_chw(&f.images[0].rgb, SIDE, SIDE, 8, &mut chw);
            chw
        })
        .collect();
    let inputs: Vec<SampleInput<'_>> = frames
        .iter()
        .enumerate()
        .map(|(t, f)| SampleInput { images: &chws[t], state: &f.state, task, advantage: true, time_s: t as f32 / 50.0 })
        .collect();
    model.values(&inputs).unwrap()
}

/// The value model learns RECAP's progress target: on the training episodes its values
/// rise towards the end (eq. td_advantage then reads progress from them), and it is
/// refused where a policy is wanted.
#[test]
fn the_value_model_learns_progress() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ckpt = dir.path().join("value");
    let opts =
        TrainOptions { kind: ModelKind::Value, value_horizon: 80, stride: 1, ..options(&data, ckpt.clone(), 40) };
    let report = train(&opts).unwrap();
    assert!(report.last_loss.unwrap() < 0.5 * report.first_loss.unwrap(), "{report:?}");
    let model = Model::load(&ckpt).unwrap();
    let v = values_of(&model, &episode(0, 80), model.task_index(TASKS[0]).unwrap());
    let (early, late) = (v[..20].iter().sum::<f32>() / 20.0, v[60..].iter().sum::<f32>() / 20.0);
    assert!(late > early + 0.3, "values should rise towards success: early {early}, late {late}");
    let e = BuiltinPolicy::load(&ckpt).err().unwrap();
    assert!(format!("{e:#}").contains("value model, not a policy"), "{e:#}");
}

/// `annotate` writes eq. td_advantage's labels into a copy of the dataset (the source
/// untouched), thresholded per task at the asked quantile, and training reads them.
#[test]
fn annotation_writes_the_labels_the_value_model_implies() {
    use learner::advantage::{Threshold, labels, td_advantages};
    use learner::annotate::{AnnotateOptions, annotate};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let value = dir.path().join("value");
    let opts =
        TrainOptions { kind: ModelKind::Value, value_horizon: 80, stride: 1, ..options(&data, value.clone(), 10) };
    train(&opts).unwrap();
    let out = dir.path().join("annotated");
    let threshold = Threshold::Quantile(0.5);
    let report = annotate(&AnnotateOptions {
        dataset: data.clone(),
        value: value.clone(),
        out: out.clone(),
        lookahead: 10,
        threshold,
        interventions: true,
    })
    .unwrap();
    assert_eq!(report.episodes, 2);
    let ds = record::lerobot::Dataset::open(&out).unwrap();
    assert!(ds.info.feature("advantage").is_some());
    assert!(record::lerobot::Dataset::open(&data).unwrap().info.feature("advantage").is_none());
    // Recompute episode 0's labels by hand from the value model.
    let model = Model::load(&value).unwrap();
    let frames = ds.read_episode(0).unwrap();
    let task = model.task_index(&ds.episodes[0].tasks[0]).unwrap();
    let v: Vec<f64> = values_of(&model, &frames, task).into_iter().map(f64::from).collect();
    let a = td_advantages(&v, 10, None);
    let entry = report.tasks.iter().find(|t| t.task == ds.episodes[0].tasks[0]).unwrap();
    let want = labels(&a, entry.delta);
    let got: Vec<bool> = frames.iter().map(|f| f.advantage.unwrap()).collect();
    assert_eq!(got, want);
    // The copy is the source plus the column: it validates, and every frame (images
    // included) is the source's.
    ds.validate().unwrap();
    let source = record::lerobot::Dataset::open(&data).unwrap().read_episode(0).unwrap();
    assert_eq!(source.len(), frames.len());
    for (a, b) in source.iter().zip(&frames) {
        assert_eq!((&a.images, a.state, a.action), (&b.images, b.state, b.action));
    }
    // One episode per task: the median splits it in half.
    assert!((entry.positive_fraction - 0.5).abs() < 0.05, "{entry:?}");
    // The policy trains on the labels.
    let loaded = learner::samples::load(
        &out,
        &learner::samples::SampleOptions {
            image_size: 8,
            cameras: vec!["cam_high".into()],
            horizon: 10,
            stride: 1,
            threads: 1,
            per_task: None,
            include_failures: false,
            value_horizon: 80,
        },
        None,
        &mut Default::default(),
    )
    .unwrap();
    assert!(loaded.advantage.iter().any(|z| *z) && loaded.advantage.iter().any(|z| !*z));
}

/// Evaluation is deterministic and thread-count independent: the same seed gives the
/// same trials (resets, outcomes, times) on one worker or two, and its resets are not
/// the collection's; each trial says where the source object ended and what reset it drew.
#[test]
fn evaluation_trials_do_not_depend_on_the_worker_count() {
    use rsi::eval::rollout::{ChunkSource, InProcess, RolloutOptions};
    use rsi::eval::{EvalOptions, eval_seed, evaluate};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ckpt = dir.path().join("ckpt");
    train(&options(&data, ckpt.clone(), 1)).unwrap();
    let scene = sim_twin::Scene::load("s3").unwrap();
    let station = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap();
    let make = || -> anyhow::Result<Box<dyn ChunkSource>> { Ok(Box::new(InProcess(BuiltinPolicy::load(&ckpt)?))) };
    let run = |threads| {
        let options = EvalOptions {
            tasks: vec!["S3-2".into()],
            episodes: 3,
            seed: 5,
            threads,
            rollout: RolloutOptions { max_seconds: 0.6, image_size: 32, ..Default::default() },
        };
        evaluate(&scene, &station, "tiny", &options, &make, &|_| {}).unwrap()
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.trials, two.trials);
    assert_eq!(one.trials.len(), 3);
    for (k, t) in one.trials.iter().enumerate() {
        assert_eq!(t.seed, Some(eval_seed(5, "S3-2", k as u64)));
        assert_ne!(t.seed, Some(motion::demo::attempt_seed(5, "S3-2", k as u64)));
        // 0.6 s in, the pencil case still lies where it was reset: about 0.21 m short of
        // the metal box's centre along the box's x (scene file: x 0.25 against 0.46, resets
        // a few cm), on the table.
        let [x, y, z] = t.source_in_target_m.expect("a twin trial says where the source ended");
        assert!((x + 0.21).abs() < 0.07 && y.abs() < 0.07 && z.abs() < 0.05, "{x} {y} {z}");
        // And the reset it was drawn, the same the twin draws for that seed.
        let twin = sim_twin::Twin::new(scene.clone(), station.clone(), t.seed.unwrap()).unwrap();
        assert_eq!(t.reset, twin.reset_sample().offsets());
        // Within the scene file's pencil-case range: x +-3 cm, y +-2 cm, yaw +-0.15 rad.
        let [dx, dy, dyaw] = t.reset["pencil_case"];
        assert!(dx.abs() <= 0.03 && dy.abs() <= 0.02 && dyaw.abs() <= 0.15 && dx != 0.0, "{dx} {dy} {dyaw}");
    }
}

/// `embodirsi dataset export`: the labels travel as text in each frame's task (the task
/// changes within an episode where the label does), images come out 224 x 224, the
/// advantage column stays, the result validates and pyarrow reads the same tasks; an
/// input given twice is written once.
#[test]
fn the_export_for_openpi_conditions_each_frame_instruction_on_its_label() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ds = record::lerobot::Dataset::open(&data).unwrap();
    // Hand-chosen labels: the first half of every episode negative, the rest positive.
    let labels: Vec<Vec<bool>> =
        ds.episodes.iter().map(|e| (0..e.length).map(|i| i >= e.length / 2).collect()).collect();
    let labelled = dir.path().join("labelled");
    record::lerobot::label::copy_with_advantage(&ds, &labels, &labelled).unwrap();
    let out = dir.path().join("export");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["dataset", "export", "--dataset"])
        .arg(&labelled)
        .arg("--dataset")
        .arg(&labelled)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ex = record::lerobot::Dataset::open(&out).unwrap();
    ex.validate().unwrap();
    assert_eq!(ex.episodes.len(), ds.episodes.len(), "the second copy of each episode is skipped");
    assert!(ex.info.feature("advantage").is_some());
    assert!(ex.cameras().iter().all(|(_, h, w)| (*h, *w) == (224, 224)));
    for (e, want) in ex.episodes.iter().zip(&labels) {
        let tasks = ex.frame_tasks(e.index).unwrap();
        let instruction = &ds.episodes[e.index as usize].meta.task;
        let expected: Vec<String> = want
            .iter()
            .map(|z| format!("{instruction} Advantage: {}", if *z { "positive" } else { "negative" }))
            .collect();
        assert_eq!(tasks, expected);
        assert_eq!(e.tasks.len(), 2, "the episode lists both of its frames' tasks: {:?}", e.tasks);
        let frames = ex.read_episode(e.index).unwrap();
        assert_eq!(frames.iter().map(|f| f.advantage.unwrap()).collect::<Vec<_>>(), *want);
        assert_eq!((frames[0].images[0].width, frames[0].images[0].height), (224, 224));
    }
    assert_eq!(ex.task_table().unwrap().len(), 4);
    // An independent reader sees the same per-frame tasks.
    let script = r#"
import sys, pyarrow.parquet as pq
root = sys.argv[1]
tasks = pq.read_table(f"{root}/meta/tasks.parquet").to_pandas()
by_index = {int(i): t for t, i in zip(tasks.index, tasks["task_index"])}
data = pq.read_table(f"{root}/data/chunk-000/file-000.parquet").to_pydict()
print(by_index[data["task_index"][0]])
print(by_index[data["task_index"][-1]])
"#;
    let py = std::process::Command::new("python3").arg("-c").arg(script).arg(&out).output().unwrap();
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let text = String::from_utf8_lossy(&py.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].ends_with("Advantage: negative") && lines[1].ends_with("Advantage: positive"), "{text}");
}
