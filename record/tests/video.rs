//! Video datasets (`dtype: video`, MP4 through ffmpeg): written as LeRobot writes them,
//! read back (ours and LeRobot's own), validated; without ffmpeg, a clear refusal.

use std::path::{Path, PathBuf};

use control::Source;
use record::lerobot::video::available_encoder;
use record::lerobot::{Dataset, DatasetSpec, DatasetWriter};
use record::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("record-video-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn spec() -> DatasetSpec {
    let cams = ["cam_high", "cam_left_wrist", "cam_right_wrist"];
    DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: cams.iter().map(|c| (c.to_string(), 48, 64)).collect(),
        video: true,
        advantage: false,
        camera_timing: false,
        privileged_objects: Vec::new(),
    }
}

/// Smooth images (video codecs are lossy: compare within a tolerance).
fn frames(n: usize, seed: usize) -> Vec<RecordedFrame> {
    (0..n)
        .map(|i| {
            let rgb: Vec<u8> = (0..48 * 64)
                .flat_map(|p| {
                    let (x, y) = (p % 64, p / 64);
                    [(x * 3 + i * 2 + seed) as u8, (y * 4 + seed) as u8, 128u8]
                })
                .collect();
            let image = CameraImage::from_rgb(64, 48, rgb);
            RecordedFrame {
                state: [0.1 * i as f32; 14],
                velocity: [0.0; 14],
                effort: [0.0; 14],
                action: [0.1 * i as f32; 14],
                source: Source::Policy,
                intervention: false,
                recovery: false,
                limited: false,
                advantage: None,
                images: vec![image.clone(), image.clone(), image],
                privileged_object_poses: Vec::new(),
            }
        })
        .collect()
}

fn meta(id: &str) -> EpisodeMeta {
    EpisodeMeta {
        task: "Put the pencil case in the metal box.".into(),
        scene: "s3".into(),
        config_id: "c".into(),
        seed: 0,
        round: 0,
        data_source: DataSource::Demo,
        success: Some(true),
        episode_id: id.into(),
        reset: Default::default(),
        events: Vec::new(),
    }
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.len() as f64
}

#[test]
fn a_video_dataset_round_trips_and_validates_or_is_refused_without_ffmpeg() {
    let root = tmp("ours");
    if available_encoder().is_none() {
        // No ffmpeg here: asking for video says so, and writes nothing half.
        let e = DatasetWriter::create(&root, spec()).err().expect("video without ffmpeg must be refused").to_string();
        assert!(e.contains("ffmpeg"), "{e}");
        eprintln!("ffmpeg is not installed: checked the refusal only (CI installs ffmpeg)");
        return;
    }
    let mut w = DatasetWriter::create(&root, spec()).unwrap();
    let (a, b) = (frames(30, 0), frames(20, 40));
    w.write_episode(&meta("a"), &a).unwrap();
    w.write_episode(&meta("b"), &b).unwrap();
    drop(w);
    let ds = Dataset::open(&root).unwrap();
    assert!(ds.has_video());
    assert_eq!(ds.validate().unwrap(), 50);
    let f = ds.info.feature("observation.images.cam_high").unwrap();
    assert_eq!((f.dtype.as_str(), f.shape.clone()), ("video", vec![48, 64, 3]));
    let back = ds.read_episode(1).unwrap();
    assert_eq!(back.len(), 20);
    assert_eq!(back[5].state, b[5].state);
    for (k, frame) in back.iter().enumerate() {
        let d = mean_abs_diff(&frame.images[2].rgb, &b[k].images[2].rgb);
        assert!(d < 6.0, "frame {k}: mean abs difference {d} after encoding");
    }
    // The official tools agree: pyarrow reads the tables, ffprobe the videos.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/check_lerobot_video.py");
    let out = std::process::Command::new(testkit::python::data_python()).arg(&script).arg(&root).output().unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));

    // A truncated video fails validation, naming the file.
    let video = root.join("videos/observation.images.cam_left_wrist/chunk-000/file-001.mp4");
    let len = std::fs::metadata(&video).unwrap().len();
    let bytes = std::fs::read(&video).unwrap();
    std::fs::write(&video, &bytes[..(len / 3) as usize]).unwrap();
    let e = Dataset::open(&root).unwrap().validate().unwrap_err().to_string();
    assert!(e.contains("cam_left_wrist/chunk-000/file-001.mp4"), "{e}");
}

#[test]
fn lerobots_own_video_dataset_reads_with_its_frames() {
    let root = testkit::data::lerobot_written(testkit::data::VIDEO_DATASET);
    let ds = Dataset::open(&root).unwrap();
    assert!(ds.has_video());
    assert_eq!(ds.cameras().len(), 3);
    if available_encoder().is_none() {
        assert!(ds.read_episode(1).unwrap_err().to_string().contains("ffmpeg"));
        return;
    }
    assert_eq!(ds.validate().unwrap(), 40);
    // Episode 1 is the second 0.4 s of the shared video files.
    let frames = ds.read_episode(1).unwrap();
    assert_eq!(frames.len(), 20);
    assert_eq!((frames[0].images[0].width, frames[0].images[0].height), (64, 48));
}
