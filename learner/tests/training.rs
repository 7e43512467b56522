//! The built-in policy trains: the loss falls, checkpoints round trip and resume
//! exactly, each training setting is stored and old checkpoints read their defaults,
//! and a checkpoint for another action dimension is refused with a clear error.

use std::path::Path;

use learner::checkpoint::{CheckpointPaths, ModelKind};
use learner::model::{BuiltinPolicy, Model, SampleInput};
use learner::train::{TrainOptions, train};
use policy_bridge::protocol::{ImageView, ObservationView};
use record::CameraImage;
use testkit::tiny::{TASKS, episode, image, tiny_dataset, train_options};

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
    let report = train(&train_options(&data, dir.path().join("ckpt"), 15)).unwrap();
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
        let mut o = train_options(&a, dir.path().join(out), 1);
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
    let report = train(&TrainOptions { per_camera: true, cameras, ..train_options(&data, ckpt.clone(), 15) }).unwrap();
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
    train(&train_options(&data, dir.path().join("straight"), 4)).unwrap();
    // Interrupted after 2 of 4 planned epochs: the learning-rate schedule is the plan's.
    train(&TrainOptions { stop_after: Some(2), ..train_options(&data, dir.path().join("split"), 4) }).unwrap();
    // Without --resume an existing checkpoint is never overwritten.
    let e = train(&train_options(&data, dir.path().join("split"), 4)).unwrap_err();
    assert!(format!("{e:#}").contains("--resume"), "{e:#}");
    // A resume continues the checkpoint's own training: asked with other settings it says
    // which, instead of ignoring them.
    let other = TrainOptions {
        resume: true,
        gripper_weight: 5.0,
        lr: 1e-3,
        ..train_options(&data, dir.path().join("split"), 4)
    };
    let e = format!("{:#}", train(&other).unwrap_err());
    assert!(e.contains("--gripper-weight 1 (asked: 5)") && e.contains("--lr 0.002 (asked: 0.001)"), "{e}");
    assert!(!e.contains("--seed"), "only what differs is named: {e}");
    let resumed = train(&TrainOptions { resume: true, ..train_options(&data, dir.path().join("split"), 4) }).unwrap();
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
        train(&TrainOptions { time_input, ..train_options(&data, ckpt.clone(), 2) }).unwrap();
        let mut policy = BuiltinPolicy::load(&ckpt).unwrap();
        let (early, late) = (at_step(&mut policy, 10), at_step(&mut policy, 70));
        assert_eq!(early == late, !time_input, "time input {time_input}: the chunk at 0.2 s and at 1.4 s");
        if time_input {
            // Written before the field existed: no `time_input`, and the time was an input.
            written_before(&ckpt, &["shape", "time_input"]);
            let mut old = BuiltinPolicy::load(&ckpt).unwrap();
            assert_eq!(at_step(&mut old, 70), late);
            // Fine-tuning it without the time input is refused with the flag to pass.
            let fine = TrainOptions { init: Some(ckpt.clone()), ..train_options(&data, dir.path().join("fine"), 1) };
            let e = train(&fine).unwrap_err();
            assert!(format!("{e:#}").contains("pass --time-input"), "{e:#}");
        }
    }
    // A value model always sees the time: progress is a function of it.
    let value = dir.path().join("value");
    train(&TrainOptions { kind: ModelKind::Value, value_horizon: 80, ..train_options(&data, value.clone(), 1) })
        .unwrap();
    assert!(Model::load(&value).unwrap().config.shape.time_input);
}

#[test]
fn the_keypoint_gain_scales_the_head_input_and_old_checkpoints_read_one() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ckpt = dir.path().join("gain");
    train(&TrainOptions { keypoint_gain: 4.0, ..train_options(&data, ckpt.clone(), 2) }).unwrap();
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
    let fine = TrainOptions { init: Some(ckpt.clone()), ..train_options(&data, dir.path().join("fine"), 1) };
    let e = train(&fine).unwrap_err();
    assert!(format!("{e:#}").contains("--keypoint-gain 4"), "{e:#}");
}

#[test]
fn state_noise_changes_the_training_and_is_stored() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let (clean, noisy) = (dir.path().join("clean"), dir.path().join("noisy"));
    train(&train_options(&data, clean.clone(), 1)).unwrap();
    train(&TrainOptions { state_noise: 0.5, ..train_options(&data, noisy.clone(), 1) }).unwrap();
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
    train(&train_options(&data, plain.clone(), 1)).unwrap();
    train(&TrainOptions { gripper_weight: 4.0, ..train_options(&data, heavy.clone(), 1) }).unwrap();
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
    let report = train(&TrainOptions { delta_actions: true, ..train_options(&data, ckpt.clone(), 15) }).unwrap();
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
    let e = train(&TrainOptions { init: Some(ckpt.clone()), ..train_options(&data, dir.path().join("abs"), 1) })
        .unwrap_err();
    assert!(format!("{e:#}").contains("delta actions"), "{e:#}");
    // A resume too.
    let e = train(&TrainOptions { resume: true, ..train_options(&data, ckpt.clone(), 16) }).unwrap_err();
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
    train(&train_options(&data, ckpt.clone(), 1)).unwrap();
    let path = ckpt.join("policy.json");
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    json["shape"]["action_dim"] = 7.into();
    std::fs::write(&path, json.to_string()).unwrap();
    let e = BuiltinPolicy::load(&ckpt).err().expect("a 7-dimensional checkpoint must be refused");
    let msg = format!("{e:#}");
    assert!(msg.contains("action dimension is 7") && msg.contains("14"), "{msg}");
    // Sizes and numbers a hostile policy.json could hold are refused before the network
    // is built (an image side of 400000 px once aborted on an 80 GB allocation).
    for (field, value, named) in [
        (["shape", "image_size"], serde_json::json!(400_000), "shape.image_size = 400000"),
        (["shape", "hidden"], serde_json::json!(1u64 << 40), "shape.hidden"),
        (["shape", "horizon"], serde_json::json!(10_000), "shape.horizon"),
        (["fps", ""], serde_json::json!(0), "fps = 0"),
        // Each width within its limit, their product (a 16384 x 16384 layer, 1 GiB) not.
        (["shape", "hidden"], serde_json::json!(16_384), "parameters: at most"),
        (["shape", "keypoint_gain"], serde_json::json!(-1.0), "shape.keypoint_gain"),
    ] {
        let mut bad = json.clone();
        bad["shape"]["action_dim"] = 14.into();
        if field[1].is_empty() {
            bad[field[0]] = value;
        } else {
            bad[field[0]][field[1]] = value;
        }
        std::fs::write(&path, bad.to_string()).unwrap();
        let e = BuiltinPolicy::load(&ckpt).err().expect("refused");
        assert!(format!("{e:#}").contains(named), "{field:?}: {e:#}");
    }
    let mut zero_std = json.clone();
    zero_std["shape"]["action_dim"] = 14.into();
    zero_std["state_norm"]["std"][3] = 0.0.into();
    std::fs::write(&path, zero_std.to_string()).unwrap();
    let e = BuiltinPolicy::load(&ckpt).err().expect("refused");
    assert!(format!("{e:#}").contains("state_norm"), "{e:#}");
    // Not a checkpoint at all: named as such.
    let e = BuiltinPolicy::load(dir.path()).err().unwrap();
    assert!(format!("{e:#}").contains("is not a checkpoint"), "{e:#}");
}
