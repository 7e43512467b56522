//! LeRobot v3.0 datasets: ours load with pyarrow and our reader, LeRobot's load with our
//! reader, validation names the file, and interrupted writes never show half an episode.

use std::path::{Path, PathBuf};

use control::Source;
use record::lerobot::{Dataset, DatasetSpec, DatasetWriter};
use record::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("embodirsi-rec-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn spec() -> DatasetSpec {
    DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: vec![("cam_high".into(), 6, 8), ("cam_left_wrist".into(), 6, 8), ("cam_right_wrist".into(), 6, 8)],
        video: false,
        advantage: false,
        camera_timing: false,
        privileged_objects: Vec::new(),
    }
}

fn frames(n: usize, seed: f32) -> Vec<RecordedFrame> {
    (0..n)
        .map(|i| {
            let mut state = [0f32; 14];
            for (j, s) in state.iter_mut().enumerate() {
                *s = 0.5 * (j as f32 + 0.1 * i as f32 + seed).sin();
            }
            let image = CameraImage::from_rgb(8, 6, (0..144).map(|k| ((k + i) % 256) as u8).collect());
            RecordedFrame {
                state,
                velocity: [0.1; 14],
                effort: [0.2; 14],
                action: state.map(|s| s + 0.01),
                source: if i > n / 2 { Source::Operator } else { Source::Policy },
                intervention: i > n / 2,
                recovery: false,
                limited: false,
                advantage: None,
                images: vec![image.clone(), image.clone(), image],
                privileged_object_poses: Vec::new(),
            }
        })
        .collect()
}

fn meta(task: &str, id: &str) -> EpisodeMeta {
    EpisodeMeta {
        task: task.into(),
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

fn write_two(root: &Path) {
    let mut w = DatasetWriter::create(root, spec()).unwrap();
    w.write_episode(&meta("Put the pencil case in the metal box.", "a"), &frames(20, 0.0)).unwrap();
    w.write_episode(&meta("Place the soda bottle on the shelf.", "b"), &frames(15, 1.0)).unwrap();
}

#[test]
fn our_dataset_reads_back_and_validates() {
    let root = tmp("ours");
    write_two(&root);
    let ds = Dataset::open(&root).unwrap();
    assert_eq!((ds.info.total_episodes, ds.info.total_frames, ds.info.total_tasks), (2, 35, 2));
    assert_eq!(ds.episodes[1].from, 20);
    assert_eq!(ds.episodes[1].tasks, vec!["Place the soda bottle on the shelf.".to_string()]);
    assert_eq!(ds.validate().unwrap(), 35);
}

#[test]
fn our_dataset_loads_with_pyarrow_with_the_documented_schema() {
    let root = tmp("pyarrow");
    write_two(&root);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/check_lerobot.py");
    let out = std::process::Command::new(testkit::python::data_python())
        .arg(&script)
        .arg(&root)
        .output()
        .expect("python3 runs (CI installs pyarrow)");
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("ok 2 35"));
}

#[test]
fn lerobots_own_datasets_open_and_validate() {
    let root = testkit::data::lerobot_written(testkit::data::IMAGE_DATASET);
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.info.total_episodes, 2);
    assert_eq!(ds.episodes[0].tasks, vec!["Put the pencil case in the metal box.".to_string()]);
    assert_eq!(ds.validate().unwrap(), 40);
}

#[test]
fn validate_names_the_file_of_a_truncated_parquet_a_wrong_info_and_a_timestamp_gap() {
    let root = tmp("bad");
    write_two(&root);
    let data = root.join("data/chunk-000/file-001.parquet");
    let bytes = std::fs::read(&data).unwrap();
    std::fs::write(&data, &bytes[..bytes.len() / 2]).unwrap();
    let err = Dataset::open(&root).unwrap().validate().unwrap_err().to_string();
    assert!(err.contains("file-001.parquet") && err.contains("parquet"), "{err}");
    std::fs::write(&data, &bytes).unwrap();

    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap();
    std::fs::write(&info, text.replace("\"v3.0\"", "\"v2.1\"")).unwrap();
    let err = Dataset::open(&root).unwrap_err().to_string();
    assert!(err.contains("info.json") && err.contains("v2.1"), "{err}");

    // The same frames claimed at 25 fps: every timestamp is off.
    std::fs::write(&info, text.replace("\"fps\": 50", "\"fps\": 25")).unwrap();
    let err = Dataset::open(&root).unwrap().validate().unwrap_err().to_string();
    assert!(err.contains("file-000.parquet") && err.contains("timestamp"), "{err}");
}

#[test]
fn an_interrupted_episode_is_absent_and_earlier_ones_stay_loadable() {
    let root = tmp("crash");
    write_two(&root);
    // A crash while writing episode 2: its data file half written, a temporary meta file.
    std::fs::write(root.join("data/chunk-000/file-002.parquet"), b"PAR1 half").unwrap();
    std::fs::write(root.join("meta/info.tmp"), b"{").unwrap();
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.info.total_episodes, 2);
    assert_eq!(ds.validate().unwrap(), 35);
    // A bad episode is refused without touching the dataset.
    let mut w_frames = frames(3, 0.0);
    w_frames[1].state[3] = f32::NAN;
    let mut again = DatasetWriter::create(&tmp("refuse"), spec()).unwrap();
    assert!(again.write_episode(&meta("x", "c"), &w_frames).is_err());
    assert_eq!(again.episodes(), 0);
}

#[test]
fn merging_two_datasets_with_one_shared_episode_counts_it_once() {
    let (a, b, out) = (tmp("merge-a"), tmp("merge-b"), tmp("merge-out"));
    let mut wa = DatasetWriter::create(&a, spec()).unwrap();
    wa.write_episode(&meta("Put the pencil case in the metal box.", "ep-1"), &frames(12, 0.0)).unwrap();
    wa.write_episode(&meta("Put the pencil case in the metal box.", "ep-2"), &frames(10, 0.5)).unwrap();
    let mut wb = DatasetWriter::create(&b, spec()).unwrap();
    // The next round's dataset carries ep-2 again (accumulated) and one new episode.
    wb.write_episode(&meta("Put the pencil case in the metal box.", "ep-2"), &frames(10, 0.5)).unwrap();
    let mut failed = meta("Place the soda bottle on the shelf.", "ep-3");
    failed.success = Some(false);
    wb.write_episode(&failed, &frames(8, 1.0)).unwrap();

    let report = record::lerobot::merge(&[a.clone(), b.clone()], &out, &Default::default()).unwrap();
    assert_eq!((report.episodes_read, report.episodes_written, report.duplicates), (4, 3, 1));
    let merged = Dataset::open(&out).unwrap();
    assert_eq!(merged.info.total_episodes, 3);
    assert_eq!(merged.validate().unwrap(), 12 + 10 + 8);
    // Frames survive the round trip, images included.
    assert_eq!(merged.read_episode(1).unwrap(), Dataset::open(&a).unwrap().read_episode(1).unwrap());

    let successes = tmp("merge-success");
    let filter = record::lerobot::MergeFilter { successful_only: true, max_per_task: Some(1) };
    let report = record::lerobot::merge(&[a, b], &successes, &filter).unwrap();
    assert_eq!((report.episodes_written, report.filtered, report.duplicates), (1, 2, 1));
}

#[test]
fn lerobots_own_episodes_read_back_frame_for_frame() {
    let root = testkit::data::lerobot_written(testkit::data::IMAGE_DATASET);
    let ds = Dataset::open(&root).unwrap();
    let frames = ds.read_episode(1).unwrap();
    assert_eq!(frames.len(), 20);
    // The data README: frame i has state[j] = 0.5 * sin(j + 0.1 i) and action = state + 0.01.
    let (i, j) = (7usize, 3usize);
    assert!((frames[i].state[j] - 0.5 * (j as f32 + 0.1 * i as f32).sin()).abs() < 1e-5);
    assert!((frames[i].action[j] - frames[i].state[j] - 0.01).abs() < 1e-5);
    assert_eq!((frames[0].images[0].width, frames[0].images[0].height), (64, 48));
}

#[test]
fn a_full_disk_is_a_clear_error_and_loses_no_completed_episode() {
    let root = tmp("full");
    let mut w = DatasetWriter::create(&root, spec()).unwrap();
    w.write_episode(&meta("Put the pencil case in the metal box.", "a"), &frames(20, 0.0)).unwrap();
    w.write_episode(&meta("Place the soda bottle on the shelf.", "b"), &frames(15, 1.0)).unwrap();
    // The next data file's temporary lands on /dev/full: every write fails with ENOSPC,
    // as on a full disk.
    std::os::unix::fs::symlink("/dev/full", root.join("data/chunk-000/file-002.parquet.tmp")).unwrap();
    let err =
        w.write_episode(&meta("Place the soda bottle on the shelf.", "c"), &frames(5, 2.0)).unwrap_err().to_string();
    assert!(err.contains("file-002.parquet.tmp") && err.contains("No space left on device"), "{err}");
    assert_eq!(w.episodes(), 2);
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.info.total_episodes, 2);
    assert_eq!(ds.validate().unwrap(), 35);
}

#[test]
fn a_streamed_episode_is_written_in_row_groups_and_an_abandoned_one_leaves_nothing() {
    let root = tmp("stream");
    let mut w = DatasetWriter::create(&root, spec()).unwrap();
    let long = frames(130, 0.0);
    let mut ep = w.begin_episode("Put the pencil case in the metal box.").unwrap();
    for f in &long {
        ep.push(f.clone()).unwrap();
    }
    assert_eq!(ep.frames(), 130);
    assert_eq!(ep.finish(&meta("Put the pencil case in the metal box.", "long")).unwrap(), 0);
    // The commit happens on the commit thread; flush waits for it.
    w.flush().unwrap();
    assert_eq!(w.episodes(), 1);
    let data = root.join("data/chunk-000/file-000.parquet");
    let reader = parquet::file::reader::SerializedFileReader::new(std::fs::File::open(&data).unwrap()).unwrap();
    use parquet::file::reader::FileReader;
    // 130 frames at 50 per row group.
    let groups: Vec<i64> = reader.metadata().row_groups().iter().map(|g| g.num_rows()).collect();
    assert_eq!(groups, vec![50, 50, 30]);

    // An abandoned episode of a new task: not visible, no temporary file, task forgotten,
    // and the next episode is unaffected by its images still in the encoders.
    let mut ep = w.begin_episode("Throw the snack bag away.").unwrap();
    for (i, f) in frames(60, 3.0).into_iter().enumerate() {
        // Per-frame tasks it added are forgotten with it too.
        match i % 3 {
            0 => ep.push(f).unwrap(),
            1 => ep.push_with_task(f, "Throw the snack bag away. Advantage: positive").unwrap(),
            _ => ep.push_with_task(f, "Throw the snack bag away. Advantage: negative").unwrap(),
        }
    }
    drop(ep);
    assert!(!root.join("data/chunk-000/file-001.parquet.tmp").exists());
    w.write_episode(&meta("Place the soda bottle on the shelf.", "next"), &frames(15, 1.0)).unwrap();
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.validate().unwrap(), 145);
    assert_eq!(ds.info.total_tasks, 2);
    assert_eq!(ds.read_episode(0).unwrap(), long);
    assert_eq!(ds.read_episode(1).unwrap(), frames(15, 1.0));
    // Images on every 4th frame only: those frames whole, the others every field but images.
    let sparse = ds.read_episode_where(0, &|k| k % 4 == 0).unwrap();
    assert_eq!(sparse.len(), long.len());
    for (k, (got, full)) in sparse.iter().zip(&long).enumerate() {
        if k % 4 == 0 {
            assert_eq!(got, full, "frame {k}");
        } else {
            assert!(got.images.is_empty(), "frame {k} has images");
            assert_eq!(RecordedFrame { images: full.images.clone(), ..got.clone() }, *full, "frame {k}");
        }
    }
    // Mismatched task at finish is refused and leaves the dataset as it was.
    let mut ep = w.begin_episode("a").unwrap();
    ep.push(frames(1, 0.0).remove(0)).unwrap();
    assert!(ep.finish(&meta("b", "x")).unwrap_err().to_string().contains("began as task"));
    assert_eq!(Dataset::open(&root).unwrap().info.total_episodes, 2);
}

#[test]
fn a_failed_commit_is_reported_and_refuses_later_episodes_without_touching_earlier_ones() {
    let root = tmp("commit-fails");
    let mut w = DatasetWriter::create(&root, spec()).unwrap();
    w.write_episode(&meta("Put the pencil case in the metal box.", "a"), &frames(20, 0.0)).unwrap();
    // The commit thread's next info.json lands on /dev/full.
    std::os::unix::fs::symlink("/dev/full", root.join("meta/info.tmp")).unwrap();
    let err = w.write_episode(&meta("x", "b"), &frames(5, 1.0)).unwrap_err().to_string();
    assert!(err.contains("episode 1 was not committed") && err.contains("No space left on device"), "{err}");
    std::fs::remove_file(root.join("meta/info.tmp")).unwrap();
    // Later episodes would carry skipped indices: refused, with the first error.
    let mut ep = w.begin_episode("x").unwrap();
    ep.push(frames(1, 0.0).remove(0)).unwrap();
    let later = ep.finish(&meta("x", "c")).unwrap_err().to_string();
    assert!(later.contains("later episodes are refused"), "{later}");
    let ds = Dataset::open(&root).unwrap();
    assert_eq!((ds.info.total_episodes, ds.validate().unwrap()), (1, 20));
    assert!(!root.join("data/chunk-000/file-001.parquet.tmp").exists());
    assert!(!root.join("data/chunk-000/file-001.parquet").exists());
}

#[test]
fn reset_parameters_and_episode_events_are_kept_per_episode() {
    use record::{EpisodeEvent, EpisodeEventKind};
    let root = tmp("events");
    let mut w = DatasetWriter::create(&root, spec()).unwrap();
    let mut m = meta("Put the pencil case in the metal box.", "ev");
    m.reset.insert("pencil_case".into(), [0.02, -0.01, 0.3]);
    m.events = vec![
        EpisodeEvent { time_s: 1.2, kind: EpisodeEventKind::RecoveryRequest, reason: "missed grasp".into() },
        EpisodeEvent { time_s: 1.3, kind: EpisodeEventKind::Correction, reason: "correction started".into() },
        EpisodeEvent { time_s: 4.0, kind: EpisodeEventKind::Outcome, reason: "success".into() },
    ];
    w.write_episode(&m, &frames(10, 0.0)).unwrap();
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.episodes[0].meta, m);
    // As plain JSON columns for other tools.
    let check = "import sys, json, pyarrow.parquet as pq\nt = pq.read_table(sys.argv[1]).to_pydict()\nassert json.loads(t['events'][0])[0]['kind'] == 'recovery_request'\nassert json.loads(t['reset'][0])['pencil_case'][2] == 0.3\n";
    let out = std::process::Command::new(testkit::python::data_python())
        .args(["-c", check])
        .arg(root.join("meta/episodes/chunk-000/file-000.parquet"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}
