//! The task-conditioned value model learns progress, and annotation writes the labels
//! of eq. td_advantage that it implies into a copy of the dataset.

use learner::checkpoint::ModelKind;
use learner::model::{BuiltinPolicy, Model, SampleInput};
use learner::train::{TrainOptions, train};
use record::RecordedFrame;
use testkit::tiny::{SIDE, TASKS, episode, tiny_dataset, train_options};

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
        TrainOptions { kind: ModelKind::Value, value_horizon: 80, stride: 1, ..train_options(&data, ckpt.clone(), 40) };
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
    let opts = TrainOptions {
        kind: ModelKind::Value,
        value_horizon: 80,
        stride: 1,
        ..train_options(&data, value.clone(), 10)
    };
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
            every_task_labels: false,
        },
        None,
        &mut Default::default(),
    )
    .unwrap();
    assert!(loaded.advantage.iter().any(|z| *z) && loaded.advantage.iter().any(|z| !*z));
}

/// Annotation applies the intervention rule to what the dataset records: where a
/// correction commanded (episode 1, frames 40..60) the labels are positive and the
/// policy's stretch before it negative, whatever the value model said; the rest of the
/// episode keeps the value model's labels.
#[test]
fn annotation_labels_a_recorded_correction_positive_and_the_policy_before_it_negative() {
    use control::Source;
    use learner::advantage::{Threshold, labels, mark_interventions, td_advantages};
    use learner::annotate::{AnnotateOptions, annotate};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let corrected = 40..60;
    testkit::tiny::write_tiny(&data, |task, frames| {
        if task == 1 {
            for f in &mut frames[corrected.clone()] {
                f.source = Source::Recovery;
                f.recovery = true;
            }
        }
    });
    let value = dir.path().join("value");
    let opts =
        TrainOptions { kind: ModelKind::Value, value_horizon: 80, stride: 1, ..train_options(&data, value.clone(), 3) };
    train(&opts).unwrap();
    let out = dir.path().join("annotated");
    let options = |interventions, out: std::path::PathBuf| AnnotateOptions {
        dataset: data.clone(),
        value: value.clone(),
        out,
        lookahead: 10,
        threshold: Threshold::Quantile(0.5),
        interventions,
    };
    let report = annotate(&options(true, out.clone())).unwrap();
    let ds = record::lerobot::Dataset::open(&out).unwrap();
    let frames = ds.read_episode(1).unwrap();
    assert!(frames[corrected.clone()].iter().all(|f| f.source == Source::Recovery), "the dataset kept the sources");
    // The labels are the value model's, with the rule applied over the recorded sources.
    let model = Model::load(&value).unwrap();
    let task = model.task_index(&ds.episodes[1].tasks[0]).unwrap();
    let v: Vec<f64> = values_of(&model, &frames, task).into_iter().map(f64::from).collect();
    let entry = report.tasks.iter().find(|t| t.task == ds.episodes[1].tasks[0]).unwrap();
    let mut want = labels(&td_advantages(&v, 10, None), entry.delta);
    let plain = want.clone();
    let sources: Vec<Source> = frames.iter().map(|f| f.source).collect();
    mark_interventions(&mut want, &sources);
    let got: Vec<bool> = frames.iter().map(|f| f.advantage.unwrap()).collect();
    assert_eq!(got, want);
    assert!(got[corrected.clone()].iter().all(|z| *z), "the correction's frames are positive");
    assert!(got[..corrected.start].iter().all(|z| !*z), "the policy's stretch before it is negative");
    assert_ne!(got, plain, "the rule changed the value model's labels here");
    // Without the rule the same frames keep the value model's labels.
    let plain_out = dir.path().join("plain");
    annotate(&options(false, plain_out.clone())).unwrap();
    let plain_got: Vec<bool> = record::lerobot::Dataset::open(&plain_out)
        .unwrap()
        .read_episode(1)
        .unwrap()
        .iter()
        .map(|f| f.advantage.unwrap())
        .collect();
    assert_eq!(plain_got, plain);
}
