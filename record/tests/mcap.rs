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

#[test]
fn the_official_reader_reads_our_log() {
    let path = std::env::temp_dir().join(format!("embodirsi-{}.mcap", std::process::id()));
    let mut log = McapLog::create(&path).unwrap();
    for k in 0..10 {
        log.log_tick(&tick(k)).unwrap();
    }
    log.log_event(&TimedEvent { tick: 3, time_ns: 6_000_000, event: Event::EStopLatched }).unwrap();
    log.log_objects(8_000_000, &[("green_cup".into(), [0.4, 0.2, 0.0], [0.0, 0.0, 0.0, 1.0])]).unwrap();
    log.log_image("cam_high", 8_000_000, "png", b"\x89PNG fake").unwrap();
    let meta = EpisodeMeta {
        task: "Put the red-cap marker in the green cup.".into(),
        scene: "s1_office".into(),
        config_id: "cell-3".into(),
        seed: 4,
        round: 1,
        data_source: DataSource::RolloutWithCorrection,
        success: Some(false),
        episode_id: "x".into(),
        reset: Default::default(),
        events: Vec::new(),
    };
    log.log_episode(20_000_000, &meta).unwrap();
    let (messages, dropped) = log.finish().unwrap();
    assert_eq!((messages, dropped), (14, 0));

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/check_mcap.py");
    let out = std::process::Command::new(testkit::python::data_python())
        .arg(&script)
        .arg(&path)
        .output()
        .expect("python3 runs (CI installs mcap)");
    assert!(out.status.success(), "{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}
