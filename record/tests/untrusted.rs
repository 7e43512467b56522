//! A dataset is untrusted input: a file that lies about its sizes, widths or paths is an
//! error naming the file and the field, never a panic, a huge allocation or a read
//! outside the dataset; `validate` refuses it too. Each case edits one field of a
//! dataset we wrote (with pyarrow where it is inside a parquet file).

use std::path::{Path, PathBuf};

use record::lerobot::{Dataset, DatasetSpec, DatasetWriter};
use record::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};

fn dataset(name: &str) -> PathBuf {
    let root = std::env::temp_dir().join(format!("embodirsi-untrusted-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let spec = DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: vec![("cam_high".into(), 6, 8)],
        video: false,
        advantage: false,
        camera_timing: false,
        privileged_objects: Vec::new(),
    };
    let mut w = DatasetWriter::create(&root, spec).unwrap();
    let frames: Vec<RecordedFrame> = (0..10)
        .map(|i| RecordedFrame {
            state: [0.1 * i as f32; 14],
            velocity: [0.0; 14],
            effort: [0.0; 14],
            action: [0.2; 14],
            source: control::Source::Policy,
            intervention: false,
            recovery: false,
            limited: false,
            advantage: None,
            images: vec![CameraImage::from_rgb(8, 6, vec![(i * 20) as u8; 144])],
            privileged_object_poses: Vec::new(),
        })
        .collect();
    let meta = EpisodeMeta {
        task: "Put the pencil case in the metal box.".into(),
        scene: "s3_household".into(),
        config_id: "c".into(),
        seed: 0,
        round: 0,
        data_source: DataSource::Demo,
        success: Some(true),
        episode_id: "e0".into(),
        reset: Default::default(),
        events: Vec::new(),
    };
    w.write_episode(&meta, &frames).unwrap();
    w.flush().unwrap();
    root
}

/// Rewrites column `column` of the parquet file `file` under `root` with pyarrow,
/// `expr` a Python expression of the old column `c` (a pyarrow array).
fn rewrite(root: &Path, file: &str, column: &str, expr: &str) {
    let script = format!(
        "import sys, pyarrow as pa, pyarrow.parquet as pq\n\
         path = sys.argv[1]\n\
         t = pq.read_table(path)\n\
         c = t.column({column:?}).combine_chunks()\n\
         t = t.set_column(t.schema.get_field_index({column:?}), {column:?}, {expr})\n\
         pq.write_table(t, path)\n"
    );
    let out = std::process::Command::new(testkit::python::data_python())
        .arg("-c")
        .arg(script)
        .arg(root.join(file))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

fn error_of(root: &Path) -> String {
    match Dataset::open(root).and_then(|d| d.read_episode(0).map(|_| d)) {
        Ok(_) => panic!("{} opened and read", root.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn a_negative_or_huge_episode_length_is_an_error_naming_it() {
    for (name, expr, said) in [
        ("negative", "pa.array([-5], pa.int64())", "length = -5"),
        ("huge", "pa.array([1 << 40], pa.int64())", "length 1099511627776"),
    ] {
        let root = dataset(name);
        rewrite(&root, "meta/episodes/chunk-000/file-000.parquet", "length", expr);
        let e = error_of(&root);
        assert!(e.contains(said) && e.contains("episodes"), "{name}: {e}");
    }
}

#[test]
fn a_state_of_the_wrong_width_is_an_error_naming_the_column() {
    let root = dataset("width");
    let expr = "pa.FixedSizeListArray.from_arrays(pa.array([0.5] * (13 * len(c)), pa.float32()), 13)";
    rewrite(&root, "data/chunk-000/file-000.parquet", "observation.state", expr);
    let e = error_of(&root);
    assert!(e.contains("`observation.state` holds 13 values per frame, expected 14"), "{e}");
    let d = Dataset::open(&root).unwrap();
    assert!(d.validate().is_err(), "validate must refuse it too");
}

#[test]
fn an_image_whose_header_claims_a_huge_size_is_refused_before_it_is_decoded() {
    // An 8-bit RGB PNG header for 100000 x 100000 px (30 GB of pixels), with valid CRCs.
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend_from_slice(&100_000u32.to_be_bytes());
    ihdr.extend_from_slice(&100_000u32.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    for (len, chunk) in [(13u32, ihdr), (2, b"IDAT\x78\x9c".to_vec()), (0, b"IEND".to_vec())] {
        png.extend_from_slice(&len.to_be_bytes());
        png.extend_from_slice(&chunk);
        png.extend_from_slice(&crc32(&chunk).to_be_bytes());
    }
    let root = dataset("png");
    let hex: String = png.iter().map(|b| format!("{b:02x}")).collect();
    let expr = format!(
        "pa.StructArray.from_arrays([pa.array([bytes.fromhex({hex:?})] * len(c), pa.binary()), \
         pa.array([None] * len(c), pa.string())], names=['bytes', 'path'])"
    );
    rewrite(&root, "data/chunk-000/file-000.parquet", "observation.images.cam_high", &expr);
    let e = error_of(&root);
    assert!(e.contains("image: 100000x100000 px, the feature says 8x6"), "{e}");
    assert!(Dataset::open(&root).unwrap().validate().is_err(), "validate must refuse it too");
}

#[test]
fn a_data_path_outside_the_dataset_is_refused() {
    for bad in ["../../../../etc/passwd", "/etc/passwd"] {
        let root = dataset("path");
        let info_path = root.join("meta/info.json");
        let mut info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&info_path).unwrap()).unwrap();
        info["data_path"] = bad.into();
        std::fs::write(&info_path, info.to_string()).unwrap();
        let e = Dataset::open(&root).unwrap_err().to_string();
        assert!(e.contains("data_path") && e.contains("inside the dataset"), "{bad}: {e}");
    }
}

/// CRC-32 (PNG's), bitwise.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for b in bytes {
        c ^= u32::from(*b);
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}
