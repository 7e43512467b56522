//! A camera's JPEG frames stored as they came: the dataset holds the same bytes, names
//! them `.jpg`, reads back as RGB of the feature's size, validates, and Pillow (what
//! LeRobot decodes image features with) reads them.

use std::path::PathBuf;
use std::sync::Arc;

use control::Source;
use record::lerobot::{Dataset, DatasetSpec, DatasetWriter};
use record::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};

/// `gst-launch-1.0 videotestsrc num-buffers=1 pattern=smpte ! video/x-raw,width=16,height=12 ! jpegenc`
const JPEG: &[u8] = include_bytes!("data/smpte-16x12.jpg");

fn frame(image: CameraImage) -> RecordedFrame {
    RecordedFrame {
        state: [0.1; 14],
        velocity: [0.0; 14],
        effort: [0.0; 14],
        action: [0.1; 14],
        source: Source::Operator,
        intervention: true,
        recovery: false,
        limited: false,
        advantage: None,
        images: vec![image],
        privileged_object_poses: Vec::new(),
    }
}

fn meta() -> EpisodeMeta {
    EpisodeMeta {
        task: "pick".into(),
        scene: "robot".into(),
        config_id: String::new(),
        seed: 0,
        round: 0,
        data_source: DataSource::Hil,
        success: Some(true),
        episode_id: "jpeg-0".into(),
        reset: Default::default(),
        events: Vec::new(),
    }
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("embodirsi-jpeg-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn jpeg_frames_are_stored_unchanged_and_read_back_as_rgb() {
    let root = tmp("store");
    let spec = DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: vec![("cam_high".into(), 12, 16)],
        video: false,
        advantage: false,
        camera_timing: false,
        privileged_objects: Vec::new(),
    };
    let mut w = DatasetWriter::create(&root, spec).unwrap();
    let jpeg: Arc<[u8]> = Arc::from(JPEG);
    let frames: Vec<_> = (0..5).map(|_| frame(CameraImage::from_jpeg(16, 12, jpeg.clone()))).collect();
    w.write_episode(&meta(), &frames).unwrap();
    drop(w);

    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.validate().unwrap(), 5);
    let back = ds.read_episode(0).unwrap();
    let img = &back[0].images[0];
    assert_eq!((img.width, img.height, img.rgb.len()), (16, 12, 16 * 12 * 3));
    // SMPTE bars: the top-left is light grey, the next bar yellow (lossy, so roughly).
    assert!(img.rgb[..3].iter().all(|&c| c > 150), "{:?}", &img.rgb[..3]);

    let data = root.join("data/chunk-000/file-000.parquet");
    let check = "import sys, io, pyarrow.parquet as pq\nfrom PIL import Image\n\
                 t = pq.read_table(sys.argv[1]).to_pydict()\n\
                 cell = t['observation.images.cam_high'][0]\n\
                 assert cell['bytes'] == open(sys.argv[2], 'rb').read(), 'the bytes as the camera sent them'\n\
                 assert cell['path'].endswith('.jpg'), cell['path']\n\
                 im = Image.open(io.BytesIO(cell['bytes']))\n\
                 assert (im.format, im.size, im.mode) == ('JPEG', (16, 12), 'RGB'), (im.format, im.size, im.mode)\n\
                 print('ok')\n";
    let fixture = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/smpte-16x12.jpg");
    let out = std::process::Command::new(testkit::python::data_python())
        .args(["-c", check])
        .arg(&data)
        .arg(fixture)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn a_jpeg_of_another_size_than_the_feature_is_refused() {
    let root = tmp("size");
    let spec = DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: vec![("cam_high".into(), 24, 32)],
        video: false,
        advantage: false,
        camera_timing: false,
        privileged_objects: Vec::new(),
    };
    let mut w = DatasetWriter::create(&root, spec).unwrap();
    // The frame claims the feature's size; its JPEG says 16x12.
    let frames = vec![frame(CameraImage::from_jpeg(32, 24, Arc::from(JPEG)))];
    let e = w.write_episode(&meta(), &frames).unwrap_err().to_string();
    assert!(e.contains("16x12"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}
