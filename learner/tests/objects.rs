//! The object bottleneck: the privileged object poses of twin datasets train the object
//! head and nothing else. The policy's inputs are the same whether the poses are there,
//! scrambled or gone; datasets without them still train; the head learns the poses from
//! the images; and the oracle's true poses reach the action head only when asked for.

use std::path::Path;

use learner::model::{Model, SampleInput};
use learner::objects::OBJECT_LABELS;
use learner::samples::{self, SampleOptions};
use learner::train::{TrainOptions, train};
use record::lerobot::DatasetWriter;
use record::{OBJECT_POSE_LEN, RecordedFrame};
use testkit::tiny::{TASKS, episode, image, tiny_meta, tiny_spec};

/// S3's objects, as a twin dataset of S3 lists them.
const OBJECTS: [&str; 7] = ["soda_bottle", "shelf", "snack_bag", "pencil_case", "metal_box", "candy_wrapper", "can"];

/// Episodes per task, each with its source put elsewhere.
const EPISODES: usize = 5;

/// Where the bright square is in episode `e` of task `task` (px): the tiny dataset's
/// image of frame `16 e`, held for the whole episode.
fn square(task: usize, e: usize) -> (f32, f32) {
    ((3 + (2 * e + 5 * task) % 10) as f32, (4 + task * 6) as f32)
}

/// Every object's pose in episode `e`: the task's source (S3's pencil case for task 0,
/// the soda bottle for task 1) where the square is, standing there, the rest fixed.
fn poses(task: usize, e: usize) -> Vec<f32> {
    let source = if task == 0 { "pencil_case" } else { "soda_bottle" };
    let (x, y) = square(task, e);
    OBJECTS
        .iter()
        .enumerate()
        .flat_map(|(k, o)| {
            let at = if *o == source { [0.3 + 0.01 * x, 0.01 * y] } else { [0.5, 0.1 * k as f32 - 0.3] };
            [at[0], at[1], 0.0, 1.0, 0.0, 0.0, 0.0]
        })
        .collect()
}

/// A dataset of [`EPISODES`] 40-frame episodes per task of the tiny dataset's two, the
/// square (and the source) put in another place in each, with the privileged poses that
/// `poses(task, episode)` gives (`None`: no privileged column at all, as a robot's dataset).
fn write(root: &Path, poses: Option<&dyn Fn(usize, usize) -> Vec<f32>>) {
    let objects = if poses.is_some() { OBJECTS.iter().map(|o| o.to_string()).collect() } else { Vec::new() };
    let mut w = DatasetWriter::create(root, tiny_spec(objects)).unwrap();
    for (k, task) in TASKS.iter().enumerate() {
        for e in 0..EPISODES {
            let meta = tiny_meta(task, e as u64, format!("tiny-{k}-{e}"));
            let frames: Vec<RecordedFrame> = episode(k, 40)
                .into_iter()
                .map(|f| RecordedFrame {
                    images: vec![image(k, 16 * e); 3],
                    privileged_object_poses: poses.map_or_else(Vec::new, |p| p(k, e)),
                    ..f
                })
                .collect();
            w.write_episode(&meta, &frames).unwrap();
        }
    }
    w.flush().unwrap();
}

fn object_options(data: &Path, out: std::path::PathBuf, epochs: u32) -> TrainOptions {
    TrainOptions { object_head: true, hidden: 32, ..testkit::tiny::train_options(data, out, epochs) }
}

fn sample_options() -> SampleOptions {
    SampleOptions {
        image_size: 8,
        cameras: vec!["cam_high".into()],
        horizon: 10,
        stride: 2,
        threads: 1,
        per_task: None,
        include_failures: false,
        value_horizon: 1,
        every_task_labels: false,
    }
}

/// The network's outputs for every sample of `data`, as the policy computes them.
fn predictions(model: &Model, data: &samples::Samples) -> Vec<Vec<[f32; 14]>> {
    let inputs: Vec<SampleInput<'_>> = (0..data.len())
        .map(|i| SampleInput {
            images: &data.images[i * data.image_len..(i + 1) * data.image_len],
            state: &data.states[i * 14..(i + 1) * 14],
            task: usize::from(data.task[i]),
            advantage: data.advantage[i],
            time_s: data.times[i],
        })
        .collect();
    model.predict(&inputs).unwrap()
}

#[test]
fn privileged_poses_never_reach_the_policys_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let (labelled, scrambled, bare) =
        (dir.path().join("labelled"), dir.path().join("scrambled"), dir.path().join("bare"));
    write(&labelled, Some(&poses));
    // Poses that say nothing about the images: far off and shuffled.
    write(&scrambled, Some(&|task, e| poses(1 - task, EPISODES - 1 - e).iter().map(|v| -3.0 * v + 0.7).collect()));
    write(&bare, None);
    let ckpt = dir.path().join("ckpt");
    train(&object_options(&labelled, ckpt.clone(), 3)).unwrap();
    let model = Model::load(&ckpt).unwrap();
    assert!(model.config.shape.object_head);

    let read = |root: &Path| {
        samples::load(root, &sample_options(), Some(&model.config.tasks), &mut Default::default()).unwrap()
    };
    let (a, b, c) = (read(&labelled), read(&scrambled), read(&bare));
    // The labels are read (and differ), or are absent and weigh nothing ...
    assert_ne!(a.object_labels, b.object_labels);
    assert!(a.label_weights.iter().any(|w| *w > 0.0));
    assert!(c.label_weights.iter().all(|w| *w == 0.0) && c.object_labels.len() == c.len() * OBJECT_LABELS);
    // ... but every policy input is the same, and so is every chunk.
    for other in [&b, &c] {
        assert_eq!(
            (&a.images, &a.states, &a.task, &a.advantage, &a.times),
            (&other.images, &other.states, &other.task, &other.advantage, &other.times)
        );
    }
    let want = predictions(&model, &a);
    assert_eq!(want, predictions(&model, &b));
    assert_eq!(want, predictions(&model, &c));
    // Handing the action head other object poses (the oracle's way in) does change them:
    // the comparison above would have seen a leak.
    let inputs = [SampleInput {
        images: &a.images[..a.image_len],
        state: &a.states[..14],
        task: 0,
        advantage: true,
        time_s: 0.0,
    }];
    let mut moved = [([0.0f32; OBJECT_LABELS], [1.0f32; OBJECT_LABELS])];
    moved[0].0.copy_from_slice(&b.object_labels[..OBJECT_LABELS]);
    assert_ne!(model.predict(&inputs).unwrap(), model.predict_with_objects(&inputs, Some(&moved)).unwrap());
    // Weights of 0 keep the head's own prediction: the same chunks as asked plainly.
    moved[0].1 = [0.0; OBJECT_LABELS];
    assert_eq!(model.predict(&inputs).unwrap(), model.predict_with_objects(&inputs, Some(&moved)).unwrap());
}

#[test]
fn datasets_without_poses_still_train_with_the_object_head() {
    let dir = tempfile::tempdir().unwrap();
    let (bare, labelled) = (dir.path().join("bare"), dir.path().join("labelled"));
    write(&bare, None);
    write(&labelled, Some(&poses));
    let alone = train(&object_options(&bare, dir.path().join("alone"), 2)).unwrap();
    assert!(alone.last_loss.unwrap().is_finite());
    // Mixed: a robot's dataset beside a twin's trains on both.
    let mixed = TrainOptions {
        datasets: vec![bare, labelled],
        ..object_options(&dir.path().join("x"), dir.path().join("mixed"), 2)
    };
    let report = train(&mixed).unwrap();
    assert_eq!(report.episodes, 4 * EPISODES);
}

#[test]
fn the_object_head_learns_the_sources_place_from_the_images() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write(&data, Some(&poses));
    let ckpt = dir.path().join("ckpt");
    train(&TrainOptions { object_weight: 5.0, ..object_options(&data, ckpt.clone(), 40) }).unwrap();
    let model = Model::load(&ckpt).unwrap();
    let s = samples::load(&data, &sample_options(), Some(&model.config.tasks), &mut Default::default()).unwrap();
    let inputs: Vec<SampleInput<'_>> = (0..s.len())
        .map(|i| SampleInput {
            images: &s.images[i * s.image_len..(i + 1) * s.image_len],
            state: &s.states[i * 14..(i + 1) * 14],
            task: usize::from(s.task[i]),
            advantage: true,
            time_s: 0.0,
        })
        .collect();
    let predicted = model.predict_objects(&inputs).unwrap();
    // The source's x against the truth, and against the best constant (its mean).
    let truth: Vec<f32> = (0..s.len()).map(|i| s.object_labels[i * OBJECT_LABELS]).collect();
    let mean = truth.iter().sum::<f32>() / truth.len() as f32;
    let rms = |f: &dyn Fn(usize) -> f32| {
        ((0..truth.len()).map(|i| (f(i) - truth[i]).powi(2)).sum::<f32>() / truth.len() as f32).sqrt()
    };
    let (head, constant) = (rms(&|i| predicted[i][0]), rms(&|_| mean));
    assert!(head < 0.5 * constant, "source x: {head:.4} m rms against {constant:.4} m for the mean");
    assert_eq!(OBJECT_POSE_LEN, 7);
}

#[test]
fn teacher_poses_train_the_action_head_on_the_truth_and_are_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write(&data, Some(&poses));
    let (plain, teacher) = (dir.path().join("plain"), dir.path().join("teacher"));
    train(&object_options(&data, plain.clone(), 2)).unwrap();
    let with = TrainOptions { teacher_poses: true, pose_noise: 0.2, ..object_options(&data, teacher.clone(), 2) };
    train(&with).unwrap();
    let (a, b) = (Model::load(&plain).unwrap(), Model::load(&teacher).unwrap());
    assert!(b.config.teacher_poses && b.config.pose_noise == 0.2 && !a.config.teacher_poses);
    // The action head saw other poses, so it trained to other weights; asked, both read
    // only the images and the state (no label is needed to act).
    let s = samples::load(&data, &sample_options(), Some(&a.config.tasks), &mut Default::default()).unwrap();
    assert_ne!(predictions(&a, &s), predictions(&b, &s));
    // A resume that asks otherwise is refused, naming the flag.
    let e = train(&TrainOptions { resume: true, teacher_poses: false, ..with.clone() }).unwrap_err();
    assert!(e.to_string().contains("--teacher-poses true (asked: false)"), "{e}");
}

/// The weights of `ckpt` whose names start with `prefix` (`enc1.weight`, ...), by name.
fn weights(ckpt: &Path, prefix: &str) -> Vec<(String, Vec<f32>)> {
    let tensors = candle_core::safetensors::load(ckpt.join("model.safetensors"), &candle_core::Device::Cpu).unwrap();
    let mut out: Vec<(String, Vec<f32>)> = tensors
        .into_iter()
        .filter(|(name, _)| name.starts_with(prefix))
        .map(|(name, t)| (name, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    assert!(!out.is_empty(), "no weights named {prefix}*");
    out
}

#[test]
fn object_encoder_epochs_keep_the_action_loss_out_of_the_encoder() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write(&data, Some(&poses));
    // Without the object loss, an encoder the action loss cannot reach keeps its seeded
    // initial weights however long it trains, while the action head learns.
    let alone = |epochs, encoder_epochs, out: &str| {
        let out = dir.path().join(out);
        let options = TrainOptions {
            object_weight: 0.0,
            object_encoder_epochs: encoder_epochs,
            teacher_poses: true,
            ..object_options(&data, out.clone(), epochs)
        };
        train(&options).unwrap();
        out
    };
    let (one, two, joint) = (alone(1, 1, "one"), alone(2, 2, "two"), alone(1, 0, "joint"));
    assert_eq!(weights(&one, "enc"), weights(&two, "enc"));
    assert_eq!(weights(&one, "obj"), weights(&two, "obj"));
    assert_ne!(weights(&one, "fc1"), weights(&two, "fc1"));
    // With the gradient through, the same first epoch moves the encoder.
    assert_ne!(weights(&one, "enc"), weights(&joint, "enc"));
    assert_eq!(Model::load(&two).unwrap().config.object_encoder_epochs, 2);
    // A resume that asks otherwise is refused, naming the flag.
    let e =
        train(&TrainOptions { resume: true, object_weight: 0.0, teacher_poses: true, ..object_options(&data, two, 3) })
            .unwrap_err();
    assert!(e.to_string().contains("--object-encoder-epochs 2 (asked: 0)"), "{e}");
}

#[test]
fn every_task_labels_teach_the_head_each_tasks_objects_on_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write(&data, Some(&poses));
    let every = SampleOptions { every_task_labels: true, ..sample_options() };
    let s = samples::load(&data, &every, None, &mut Default::default()).unwrap();
    let tasks = s.tasks.len();
    assert_eq!(s.task_labels.len(), s.len() * tasks * OBJECT_LABELS);
    // The pencil case (the source of the tiny dataset's first task) asked on a frame of
    // the bottle's episodes: where the fixture put it for every one of them, and counted.
    let index = |instruction: &str| s.tasks.iter().position(|t| t == instruction).unwrap();
    let (case, bottle) = (index(TASKS[0]), index(TASKS[1]));
    let case_at = [0.5, 0.1 * OBJECTS.iter().position(|o| *o == "pencil_case").unwrap() as f32 - 0.3];
    let frame = (0..s.len()).find(|&i| usize::from(s.task[i]) == bottle).unwrap();
    let row = |i: usize, t: usize| (i * tasks + t) * OBJECT_LABELS;
    let (labels, weights) = (&s.task_labels, &s.task_label_weights);
    let near = |a: f32, b: f32| (a - b).abs() < 1e-6;
    assert!(near(labels[row(frame, case)], case_at[0]) && near(labels[row(frame, case) + 1], case_at[1]));
    assert_eq!(weights[row(frame, case)], 1.0);
    // The frame's own task's row is its own label.
    let own = frame * OBJECT_LABELS..(frame + 1) * OBJECT_LABELS;
    assert_eq!(&labels[row(frame, bottle)..row(frame, bottle) + OBJECT_LABELS], &s.object_labels[own]);

    // Trained with them, the head places the pencil case on the bottle's frames; trained
    // on each frame's own task alone, it was never asked there and does not.
    let error_on_other_frames = |every_task_labels: bool, out: &str| {
        let ckpt = dir.path().join(out);
        let options = TrainOptions { object_weight: 5.0, every_task_labels, ..object_options(&data, ckpt.clone(), 30) };
        train(&options).unwrap();
        let model = Model::load(&ckpt).unwrap();
        assert_eq!(model.config.every_task_labels, every_task_labels);
        let frames: Vec<usize> = (0..s.len()).filter(|&i| usize::from(s.task[i]) == bottle).collect();
        let inputs: Vec<SampleInput<'_>> = frames
            .iter()
            .map(|&i| SampleInput {
                images: &s.images[i * s.image_len..(i + 1) * s.image_len],
                state: &s.states[i * 14..(i + 1) * 14],
                task: case,
                advantage: true,
                time_s: 0.0,
            })
            .collect();
        let predicted = model.predict_objects(&inputs).unwrap();
        let squared: f32 = predicted.iter().map(|p| (p[0] - case_at[0]).powi(2) + (p[1] - case_at[1]).powi(2)).sum();
        (squared / frames.len() as f32).sqrt()
    };
    let (with, without) = (error_on_other_frames(true, "every"), error_on_other_frames(false, "own"));
    assert!(
        with < 0.25 * without,
        "the pencil case on the bottle's frames: {with:.4} m rms with, {without:.4} m without"
    );
}

#[test]
fn action_keypoints_are_a_second_set_the_checkpoint_keeps() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write(&data, Some(&poses));
    let (plain, own) = (dir.path().join("plain"), dir.path().join("own"));
    train(&object_options(&data, plain.clone(), 2)).unwrap();
    let with = TrainOptions { action_keypoints: 3, ..object_options(&data, own.clone(), 2) };
    train(&with).unwrap();
    let (a, b) = (Model::load(&plain).unwrap(), Model::load(&own).unwrap());
    assert_eq!((a.config.shape.action_keypoints, b.config.shape.action_keypoints), (0, 3));
    // The second set's maps (weight and bias) are stored with the rest, and the head
    // reads them: the two policies act differently on the same frames.
    assert_eq!(weights(&own, "act3").len(), 2);
    let s = samples::load(&data, &sample_options(), Some(&b.config.tasks), &mut Default::default()).unwrap();
    assert_ne!(predictions(&a, &s), predictions(&b, &s));
    // A resume that asks otherwise is refused, naming the flag.
    let e = train(&TrainOptions { resume: true, action_keypoints: 0, ..with.clone() }).unwrap_err();
    assert!(e.to_string().contains("--action-keypoints 3 (asked: 0)"), "{e}");
}
