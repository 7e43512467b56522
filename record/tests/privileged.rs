//! The privileged, training-only object-pose column of twin datasets: written and read
//! back frame for frame, declared outside `observation.*`, kept by a merge only where
//! every input has the same objects, and checked (names, widths, values) both ways.

use std::path::{Path, PathBuf};

use control::Source;
use record::lerobot::{Dataset, DatasetSpec, DatasetWriter, MergeFilter, PRIVILEGED_OBJECT_POSES, merge};
use record::{CameraImage, DataSource, EpisodeMeta, OBJECT_POSE_LEN, RecordedFrame};

const OBJECTS: [&str; 2] = ["soda_bottle", "shelf"];

fn spec(objects: &[&str]) -> DatasetSpec {
    DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: vec![("cam_high".into(), 6, 8)],
        video: false,
        advantage: false,
        camera_timing: false,
        privileged_objects: objects.iter().map(|o| o.to_string()).collect(),
    }
}

fn frames(n: usize, objects: usize) -> Vec<RecordedFrame> {
    (0..n)
        .map(|i| RecordedFrame {
            state: [0.1 * i as f32; 14],
            velocity: [0.0; 14],
            effort: [0.0; 14],
            action: [0.2; 14],
            source: Source::Policy,
            intervention: false,
            recovery: false,
            limited: false,
            advantage: None,
            images: vec![CameraImage::from_rgb(8, 6, vec![i as u8; 144])],
            privileged_object_poses: (0..objects * OBJECT_POSE_LEN).map(|k| 0.01 * (i * 10 + k) as f32).collect(),
        })
        .collect()
}

fn meta(id: &str) -> EpisodeMeta {
    EpisodeMeta {
        task: "Place the soda bottle on the shelf.".into(),
        scene: "s3_household".into(),
        config_id: "cell-0".into(),
        seed: 1,
        round: 0,
        data_source: DataSource::Demo,
        success: Some(true),
        episode_id: id.into(),
        reset: Default::default(),
        events: Vec::new(),
    }
}

fn write(root: &Path, objects: &[&str], id: &str) -> Vec<RecordedFrame> {
    let mut w = DatasetWriter::create(root, spec(objects)).unwrap();
    let f = frames(12, objects.len());
    w.write_episode(&meta(id), &f).unwrap();
    w.flush().unwrap();
    f
}

#[test]
fn poses_read_back_frame_for_frame_outside_the_observations() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("d");
    let written = write(&root, &OBJECTS, "a");
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.privileged_objects().unwrap(), OBJECTS);
    assert_eq!(ds.read_episode(0).unwrap(), written);
    assert_eq!(ds.validate().unwrap(), 12);
    let feature = ds.info.feature(PRIVILEGED_OBJECT_POSES).unwrap();
    assert_eq!(feature.shape, [2 * OBJECT_POSE_LEN]);
    assert_eq!(feature.names.unwrap()[7], "shelf.x");
    // Inputs LeRobot and openpi read are `observation.*`: the poses are none of them.
    assert!(!PRIVILEGED_OBJECT_POSES.starts_with("observation."));
    // A dataset without the column reads frames without poses.
    let bare = dir.path().join("bare");
    write(&bare, &[], "b");
    let ds = Dataset::open(&bare).unwrap();
    assert!(ds.privileged_objects().unwrap().is_empty());
    assert!(ds.read_episode(0).unwrap().iter().all(|f| f.privileged_object_poses.is_empty()));
}

#[test]
fn a_merge_keeps_the_poses_only_where_every_input_has_the_same_objects() {
    let dir = tempfile::tempdir().unwrap();
    let [a, b, c]: [PathBuf; 3] = ["a", "b", "c"].map(|n| dir.path().join(n));
    let written = write(&a, &OBJECTS, "a");
    write(&b, &OBJECTS, "b");
    write(&c, &["soda_bottle"], "c");
    let same = dir.path().join("same");
    merge(&[a.clone(), b], &same, &MergeFilter::default()).unwrap();
    let ds = Dataset::open(&same).unwrap();
    assert_eq!(ds.privileged_objects().unwrap(), OBJECTS);
    assert_eq!(ds.read_episode(0).unwrap(), written);
    let mixed = dir.path().join("mixed");
    merge(&[a, c], &mixed, &MergeFilter::default()).unwrap();
    let ds = Dataset::open(&mixed).unwrap();
    assert!(ds.privileged_objects().unwrap().is_empty());
    assert!(ds.read_episode(1).unwrap().iter().all(|f| f.privileged_object_poses.is_empty()));
}

#[test]
fn bad_poses_and_names_are_refused_with_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    for bad in [&["soda.bottle"][..], &["a", "a"], &[""]] {
        let e = DatasetWriter::create(&dir.path().join(format!("n{}", bad.len())), spec(bad)).err().unwrap();
        assert!(e.to_string().contains("privileged object"), "{e}");
    }
    let mut w = DatasetWriter::create(&dir.path().join("w"), spec(&OBJECTS)).unwrap();
    for (k, broken) in [frames(3, 1), {
        let mut f = frames(3, 2);
        f[1].privileged_object_poses[3] = f32::NAN;
        f
    }]
    .into_iter()
    .enumerate()
    {
        let e = w.write_episode(&meta(&format!("e{k}")), &broken).unwrap_err();
        assert!(e.to_string().contains("privileged pose values (want 14, all finite)"), "{e}");
    }
    // A reader refuses value names that do not spell whole poses.
    let root = dir.path().join("names");
    write(&root, &OBJECTS, "a");
    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap().replace("\"shelf.qz\"", "\"shelf.qq\"");
    std::fs::write(&info, text).unwrap();
    let e = Dataset::open(&root).unwrap().privileged_objects().unwrap_err();
    assert!(e.to_string().contains("\"shelf.qq\" should be `shelf.qz`"), "{e}");
}
