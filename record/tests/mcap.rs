//! MCAP logs: read back by the official Python reader with the expected channels and schemas.

use std::path::Path;

use control::{Event, JointCommand, JointVector, RobotState, Source, TickFlags, TickRecord, TimedEvent};
use record::mcap_log::McapLog;
use record::{DataSource, EpisodeMeta};

fn tick(k: u64) -> TickRecord {
    TickRecord {
        tick: k,
        time_ns: k * 2_000_000,
        policy_step: k / 10,
        state: RobotState {
            time_ns: k * 2_000_000,
            position: JointVector::splat(0.1 * k as f64),
            ..RobotState::default()
        },
        command: JointCommand::position(JointVector::splat(0.1 * k as f64 + 0.01)),
        source: Source::Policy,
        flags: TickFlags::default(),
        records_dropped: 0,
        events_dropped: 0,
    }
}

/// `got` (numbers as Python printed them, read back by serde_json, whose default float
/// parser may land an ulp off the shortest round-trip text) holds `want`'s values.
fn assert_numbers(got: &serde_json::Value, want: &[f64]) {
    let got: Vec<f64> = got.as_array().unwrap_or_else(|| panic!("{got}")).iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(got.len(), want.len(), "{got:?} against {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= 4.0 * f64::EPSILON * w.abs().max(1e-300), "{got:?} against {want:?}");
    }
}

fn meta() -> EpisodeMeta {
    EpisodeMeta {
        task: "Put the red-cap marker in the green cup.".into(),
        scene: "s1_office".into(),
        config_id: "cell-3".into(),
        seed: 4,
        round: 1,
        data_source: DataSource::RolloutWithCorrection,
        success: Some(false),
        episode_id: "x".into(),
        reset: [("marker".to_string(), [0.01, -0.02, 0.1])].into_iter().collect(),
        events: Vec::new(),
    }
}

/// Every message the official reader returns is the one we wrote, in time order: the
/// joint states with their values, the event, the transform, the image's bytes and the
/// episode's metadata.
#[test]
fn the_official_reader_reads_back_every_message_we_wrote() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("log.mcap");
    let mut log = McapLog::create(&path).unwrap();
    for k in 0..10 {
        log.log_tick(&tick(k)).unwrap();
    }
    let estop = TimedEvent { tick: 3, time_ns: 6_000_000, event: Event::EStopLatched };
    log.log_event(&estop).unwrap();
    let cup = ("green_cup".to_string(), [0.4, 0.2, 0.0], [0.0, 0.0, 0.38268343236508984, 0.9238795325112867]);
    log.log_objects(8_000_000, std::slice::from_ref(&cup)).unwrap();
    let png: Vec<u8> = b"\x89PNG\r\n\x1a\n".iter().copied().chain((0..=255u8).rev()).collect();
    log.log_image("cam_high", 8_000_000, "png", &png).unwrap();
    log.log_episode(20_000_000, &meta()).unwrap();
    let (messages, dropped) = log.finish().unwrap();
    assert_eq!((messages, dropped), (14, 0));

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/check_mcap.py");
    let out = std::process::Command::new(testkit::python::data_python()).arg(&script).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let read: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let expected_channels = [
        ("/joint_states", "embodirsi.JointStates"),
        ("/events", "foxglove.Log"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/episode", "embodirsi.Episode"),
        ("/camera/cam_high", "foxglove.CompressedImage"),
    ];
    for (topic, schema) in expected_channels {
        assert_eq!(read["channels"][topic], serde_json::json!({"schema": schema, "encoding": "json"}), "{topic}");
    }
    assert_eq!(read["metadata"]["embodirsi"]["messages"], "14");
    let got = read["messages"].as_array().unwrap();
    assert_eq!(got.len(), 14, "{got:?}");
    // Log-time order: ticks 0..4 (0-8 ms), the e-stop at 6 ms among them, ...
    let at = |ms: u64| ms * 1_000_000;
    let mut ticks = got.iter().filter(|m| m["topic"] == "/joint_states");
    for k in 0..10u64 {
        let m = ticks.next().unwrap_or_else(|| panic!("joint state {k} missing"));
        let r = tick(k);
        assert_eq!(m["log_time"], r.time_ns);
        assert_eq!(m["publish_time"], r.time_ns);
        let b = &m["body"];
        assert_eq!(b["tick"], k);
        assert_eq!(b["name"], serde_json::json!(control::JOINT_NAMES));
        assert_numbers(&b["position"], &r.state.position.0);
        assert_numbers(&b["command"], &r.command.position.0);
        assert_numbers(&b["velocity"], &r.state.velocity.0);
        assert_numbers(&b["effort"], &r.state.effort.0);
        assert_eq!(b["source"], "policy");
        assert_eq!(b["timestamp"], serde_json::json!({"sec": 0, "nsec": r.time_ns}));
    }
    let event = got.iter().find(|m| m["topic"] == "/events").unwrap();
    assert_eq!(event["log_time"], at(6));
    assert_eq!(event["body"]["level"], 4);
    assert_eq!(event["body"]["name"], "control_loop");
    assert_eq!(event["body"]["line"], 3);
    assert_eq!(event["body"]["message"], serde_json::to_string(&estop.event).unwrap());
    let tf = got.iter().find(|m| m["topic"] == "/tf").unwrap();
    assert_eq!(tf["log_time"], at(8));
    let t = &tf["body"]["transforms"][0];
    assert_eq!((&t["parent_frame_id"], &t["child_frame_id"]), (&"world".into(), &"green_cup".into()));
    let xyz =
        |v: &serde_json::Value, keys: &[&str]| -> serde_json::Value { keys.iter().map(|k| v[*k].clone()).collect() };
    assert_numbers(&xyz(&t["translation"], &["x", "y", "z"]), &cup.1);
    assert_numbers(&xyz(&t["rotation"], &["x", "y", "z", "w"]), &cup.2);
    let image = got.iter().find(|m| m["topic"] == "/camera/cam_high").unwrap();
    assert_eq!(image["log_time"], at(8));
    assert_eq!((&image["body"]["format"], &image["body"]["frame_id"]), (&"png".into(), &"cam_high".into()));
    let hex: String = png.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(image["body"]["data"], hex, "the image bytes come back as written");
    let episode = got.iter().find(|m| m["topic"] == "/episode").unwrap();
    assert_eq!(episode["log_time"], at(20));
    assert_eq!(episode["body"], serde_json::to_value(meta()).unwrap());
    // Sequence numbers count the messages in the order they were written.
    let mut sequences: Vec<u64> = got.iter().map(|m| m["sequence"].as_u64().unwrap()).collect();
    sequences.sort_unstable();
    assert_eq!(sequences, (0..14).collect::<Vec<_>>());
}

/// `recover` of hostile or damaged input: garbage and a file damaged from its first
/// record are errors (not "0 messages"), a record claiming u64::MAX bytes ends what is
/// salvaged instead of panicking, a finished file reads as complete, and the output is
/// written whole (no temporary file left, nothing at `out` after an error).
#[test]
fn recover_refuses_garbage_bounds_record_lengths_and_writes_whole_files() {
    use record::mcap_log::recover;
    let dir = tempfile::tempdir().unwrap();
    let (log_path, out) = (dir.path().join("log.mcap"), dir.path().join("out.mcap"));
    let mut log = McapLog::create(&log_path).unwrap();
    // Enough ticks for several chunks.
    for k in 0..20_000 {
        log.log_tick(&tick(k)).unwrap();
    }
    log.finish().unwrap();
    let whole = std::fs::read(&log_path).unwrap();
    let r = recover(&log_path, &out).unwrap();
    assert_eq!((r.messages, r.input_complete), (20_000, true));

    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, (0..4096u32).map(|i| i.wrapping_mul(2654435761) as u8).collect::<Vec<_>>()).unwrap();
    let _ = std::fs::remove_file(&out);
    let e = recover(&garbage, &out).unwrap_err().to_string();
    assert!(e.contains("not an MCAP file"), "{e}");
    assert!(!out.exists());

    // The magic, then a record that claims u64::MAX bytes.
    let huge = dir.path().join("huge.mcap");
    let mut bytes = whole[..8].to_vec();
    bytes.push(0x01);
    bytes.extend_from_slice(&u64::MAX.to_le_bytes());
    bytes.extend_from_slice(&[0u8; 64]);
    std::fs::write(&huge, &bytes).unwrap();
    let e = recover(&huge, &out).unwrap_err().to_string();
    assert!(e.contains("no readable message"), "{e}");
    assert!(!out.exists());

    // A good file whose tail is overwritten with a huge length: what came before is kept.
    let cut = dir.path().join("cut.mcap");
    let mut bytes = whole[..whole.len() / 2].to_vec();
    bytes.push(0x06);
    bytes.extend_from_slice(&u64::MAX.to_le_bytes());
    std::fs::write(&cut, &bytes).unwrap();
    let r = recover(&cut, &out).unwrap();
    assert!(!r.input_complete && r.messages > 0 && r.messages < 20_000, "{r:?}");
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(names.iter().all(|n| !n.to_string_lossy().ends_with(".tmp")), "{names:?}");

    // A chunk that declares 4e18 uncompressed bytes: the mcap crate reserved them and
    // the process aborted (fuzzing found it). The chunks before it are kept.
    let mut bytes = whole.clone();
    let mut at = 8;
    let mut chunks = 0;
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == 0x06 {
            chunks += 1;
            if chunks == 2 {
                bytes[at + 25..at + 33].copy_from_slice(&0x4240_0000_0001_1010u64.to_le_bytes());
                break;
            }
        }
        at += 9 + len;
    }
    assert_eq!(chunks, 2, "the log has several chunks");
    let bomb = dir.path().join("bomb.mcap");
    std::fs::write(&bomb, &bytes).unwrap();
    let r = recover(&bomb, &out).unwrap();
    assert!(!r.input_complete && r.messages > 0 && r.messages < 20_000, "{r:?}");
}
