//! The rig file and calibration YAML: what they accept, and errors that name the field.

use std::path::Path;

use cameras::rig::{Calibration, DeviceFormat, Mount, WristArm};
use cameras::{CameraError, PixelFormat, Rig, SourceSpec};

fn parse(text: &str) -> Result<Rig, CameraError> {
    Rig::parse(text, "rig.toml", Path::new("."))
}

const ONE: &str = r#"
[[camera]]
name = "cam_high"
width = 640
height = 480
fps = 30
pipeline = "videotestsrc is-live=true"
stale_after_ms = 100
fov_y_deg = 55
mount = { world = { eye = [0.0, 0.0, 0.6], look_at = [0.4, 0.0, 0.0] } }
"#;

#[test]
fn the_shipped_rig_is_alohas_three_cameras_with_the_twins_default_model() {
    let rig = Rig::aloha_default();
    let names: Vec<_> = rig.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["cam_high", "cam_left_wrist", "cam_right_wrist"]);
    let high = &rig.cameras[0];
    assert_eq!((high.width, high.height, high.fps, high.stale_after_ns), (640, 480, 30, 200_000_000));
    assert_eq!(high.source, SourceSpec::Device { path: "/dev/CAM_HIGH".into(), format: DeviceFormat::Mjpeg });
    assert!((high.intrinsics.fov_y(480).to_degrees() - 55.0).abs() < 1e-9);
    assert!(matches!(rig.cameras[2].mount, Mount::Wrist { arm: WristArm::Right, .. }));
}

#[test]
fn a_pipeline_source_defaults_to_rgb_frames() {
    let rig = parse(ONE).unwrap();
    assert_eq!(
        rig.cameras[0].source,
        SourceSpec::Pipeline { description: "videotestsrc is-live=true".into(), format: PixelFormat::Rgb8 }
    );
    assert_eq!(rig.cameras[0].frame_interval_ns(), 33_333_333);
}

#[test]
fn bad_values_are_errors_that_name_the_field() {
    let cases = [
        ("width = 640", "width = 0", "camera[0].width"),
        ("fps = 30", "fps = 1000", "camera[0].fps"),
        ("stale_after_ms = 100", "stale_after_ms = nan", "camera[0].stale_after_ms"),
        ("stale_after_ms = 100", "stale_after_ms = -1", "camera[0].stale_after_ms"),
        ("fov_y_deg = 55", "fov_y_deg = 200", "camera[0].fov_y_deg"),
        ("fov_y_deg = 55", "", "camera[0].calibration"),
        ("pipeline = \"videotestsrc is-live=true\"", "", "camera[0].device"),
        ("pipeline = \"videotestsrc is-live=true\"", "device = \"/dev/video0\"", "camera[0].format"),
        ("name = \"cam_high\"", "name = \"cam high\"", "camera[0].name"),
        ("look_at = [0.4, 0.0, 0.0]", "look_at = [0.0, 0.0, 0.0]", "camera[0].mount"),
        ("eye = [0.0, 0.0, 0.6]", "eye = [0.0, 0.0, inf]", "camera[0].mount"),
    ];
    for (from, to, field) in cases {
        let text = ONE.replace(from, to);
        let e = parse(&text).expect_err(&format!("{to:?} must be refused")).to_string();
        assert!(e.contains(field), "{to:?}: {e}");
    }
    let twice = format!("{ONE}{ONE}");
    assert!(parse(&twice).unwrap_err().to_string().contains("camera[1].name"));
    assert!(parse("").unwrap_err().to_string().contains("rig.toml"));
    assert!(parse(&ONE.replace("fps = 30", "fps = 30\nexposure = 3")).is_err(), "unknown keys are refused");
}

const ROS_YAML: &str = "\
image_width: 1280
image_height: 960
camera_name: cam_high
camera_matrix:
  rows: 3
  cols: 3
  data: [900.0, 0.0, 639.5, 0.0, 902.0, 479.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.1, 0.05, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [900.0, 0.0, 639.5, 0.0, 0.0, 902.0, 479.5, 0.0, 0.0, 0.0, 1.0, 0.0]
";

const OPENCV_YAML: &str = "%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 450.0, 0., 320.0, 0., 451.0, 240.0, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.01, -0.02, 0., 0., 0. ]
";

#[test]
fn ros_and_opencv_calibrations_are_read_and_scaled_to_the_rigs_resolution() {
    let ros = Calibration::parse(ROS_YAML, "cam_high.yaml").unwrap();
    assert_eq!((ros.width, ros.height, ros.camera_name.as_deref()), (1280, 960, Some("cam_high")));
    assert_eq!(ros.intrinsics.distortion, [-0.1, 0.05, 0.0, 0.0, 0.0]);
    let half = ros.intrinsics_at(640, 480).unwrap();
    assert_eq!((half.fx, half.fy, half.cx, half.cy), (450.0, 451.0, 319.5, 239.5));
    assert!(ros.intrinsics_at(640, 360).unwrap_err().contains("aspect ratio"));

    let cv = Calibration::parse(OPENCV_YAML, "cv.yml").unwrap();
    assert_eq!(
        (cv.intrinsics.fx, cv.intrinsics.cy, cv.intrinsics.distortion_model.as_str()),
        (450.0, 240.0, "plumb_bob")
    );

    let bad = ROS_YAML.replace("900.0, 0.0, 639.5", "-900.0, 0.0, 639.5");
    assert!(Calibration::parse(&bad, "c.yaml").unwrap_err().to_string().contains("camera_matrix"));
    let short = ROS_YAML.replace("data: [900.0, 0.0, 639.5, 0.0,", "data: [");
    assert!(Calibration::parse(&short, "c.yaml").unwrap_err().to_string().contains("camera_matrix"));
}

#[test]
fn a_rig_reads_its_calibration_file_beside_it() {
    let dir = std::env::temp_dir().join(format!("cameras-rig-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("cam_high.yaml"), ROS_YAML).unwrap();
    let text = ONE.replace("fov_y_deg = 55", "calibration = \"cam_high.yaml\"");
    std::fs::write(dir.join("rig.toml"), &text).unwrap();
    let rig = Rig::load(&dir.join("rig.toml")).unwrap();
    assert_eq!(rig.cameras[0].intrinsics.fx, 450.0);
    let wrong = text.replace("height = 480", "height = 400");
    std::fs::write(dir.join("rig.toml"), wrong).unwrap();
    let e = Rig::load(&dir.join("rig.toml")).unwrap_err().to_string();
    assert!(e.contains("cam_high.yaml") && e.contains("aspect ratio"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
