//! The "R2+10" path: a checkpoint trained on the twin's data fine-tunes (`init`) on a
//! dataset as the robot process records it: each camera's JPEG as it came, at the rig's
//! 4:3 aspect, with camera timing columns.

use std::sync::Arc;

use control::Source;
use learner::model::BuiltinPolicy;
use learner::train::{TrainOptions, train};
use policy_bridge::protocol::{ImageView, ObservationView};
use record::lerobot::{Dataset, DatasetSpec, DatasetWriter};
use record::{CameraImage, DataSource, EpisodeMeta, FrameTiming, RecordedFrame};
use testkit::tiny::{TASKS, episode, tiny_dataset, train_options};

/// `gst-launch-1.0 videotestsrc num-buffers=1 pattern=smpte ! video/x-raw,width=16,height=12 ! jpegenc`
const JPEG: &[u8] = include_bytes!("../../record/tests/data/smpte-16x12.jpg");

/// One HIL episode of task 0: the operator's frames, three cameras of 16 x 12 JPEG, each
/// camera frame held for two 50 Hz rows.
fn write_robot_dataset(root: &std::path::Path) {
    let cameras = ["cam_high", "cam_left_wrist", "cam_right_wrist"];
    let spec = DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: cameras.iter().map(|c| (c.to_string(), 12, 16)).collect(),
        video: false,
        advantage: false,
        camera_timing: true,
        privileged_objects: Vec::new(),
    };
    let mut w = DatasetWriter::create(root, spec).unwrap();
    let jpeg: Arc<[u8]> = Arc::from(JPEG);
    let frames: Vec<RecordedFrame> = episode(0, 60)
        .into_iter()
        .enumerate()
        .map(|(i, f)| {
            let timing = FrameTiming { seq: i as u64 / 2, age_ms: (i % 2) as f32 * 20.0 };
            let image = CameraImage::from_jpeg(16, 12, jpeg.clone()).with_timing(timing);
            RecordedFrame { source: Source::Operator, intervention: true, images: vec![image; 3], ..f }
        })
        .collect();
    let meta = EpisodeMeta {
        task: TASKS[0].into(),
        scene: "robot".into(),
        config_id: String::new(),
        seed: 0,
        round: 0,
        data_source: DataSource::Hil,
        success: Some(true),
        episode_id: "hil-0".into(),
        reset: Default::default(),
        events: Vec::new(),
    };
    w.write_episode(&meta, &frames).unwrap();
    w.flush().unwrap();
}

#[test]
fn a_sim_checkpoint_fine_tunes_on_the_robots_jpeg_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (sim, robot) = (dir.path().join("sim"), dir.path().join("robot"));
    tiny_dataset(&sim);
    write_robot_dataset(&robot);
    let ds = Dataset::open(&robot).unwrap();
    assert_eq!(ds.validate().unwrap(), 60);
    let back = ds.read_episode(0).unwrap();
    assert_eq!(back[5].images[1].timing, Some(FrameTiming { seq: 2, age_ms: 20.0 }));
    assert_eq!(back[5].images[1].rgb.len(), 16 * 12 * 3);

    train(&train_options(&sim, dir.path().join("sim-ckpt"), 3)).unwrap();
    let fine = TrainOptions {
        datasets: vec![robot.clone()],
        init: Some(dir.path().join("sim-ckpt")),
        ..train_options(&robot, dir.path().join("robot-ckpt"), 2)
    };
    let report = train(&fine).unwrap();
    // Every second frame is a sample (the options' stride of 2).
    assert_eq!((report.samples, report.epochs), (30, 2));
    // The fine-tuned policy answers an observation with a 4:3 camera image.
    let img = &back[10].images[0];
    let mut policy = BuiltinPolicy::load(&dir.path().join("robot-ckpt")).unwrap();
    let obs = ObservationView {
        state: back[10].state,
        images: vec![("cam_high", ImageView { height: img.height, width: img.width, rgb: &img.rgb })],
        prompt: TASKS[0],
        advantage: None,
        episode: 0,
        step: 10,
        timestamp_ns: 0,
    };
    let chunk = policy.chunk(&obs).unwrap();
    assert!(!chunk.is_empty() && chunk.iter().flatten().all(|v| v.is_finite()));
}
