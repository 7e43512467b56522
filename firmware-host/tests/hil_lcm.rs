//! HIL takeover over LCM, end to end: `firmware-host run` (HIL collection mode) against
//! the emulator, an operator speaking the official LCM library watches the state, takes
//! over, commands a pose, hands back and marks the episode. Inside a network namespace
//! the test creates (multicast on its loopback).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

mod common;

const TEST: &str = "an_operator_on_lcm_takes_over_commands_a_pose_and_hands_back";

#[test]
fn an_operator_on_lcm_takes_over_commands_a_pose_and_hands_back() {
    let venv = common::lcm_venv();
    if !common::inside_netns(TEST) {
        return;
    }
    let bin = env!("CARGO_BIN_EXE_firmware-host");
    let (d, bus, mut emu) = common::emulated_station("hil");
    let key = common::operator_key(&d);
    std::fs::write(
        d.join("run.toml"),
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{driver}[loop]\nmode = \"hil_collection\"\n\
             [run]\nseconds = 4.0\n[lcm]\nenabled = true\nkey_file = {key:?}\n\
             [recording]\ndataset = {:?}\ntask = \"Hand the pen over.\"\n",
            d.join("dataset"),
            driver = common::SHARED_CPU_DRIVER,
        ),
    )
    .unwrap();
    let run = Command::new(bin)
        .args(["run", "--config"])
        .arg(d.join("run.toml"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The operator: lcm-gen's classes over the official library.
    let gen_out = d.join("gen");
    common::lcm_gen(&venv, &["robot_state_t", "joint_command_t", "operator_event_t"], &gen_out);
    std::thread::sleep(Duration::from_millis(800)); // the run's startup
    let operator = Command::new(venv.join("bin/python"))
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/lcm_operator.py"))
        .arg(&gen_out)
        .arg(&key)
        .output()
        .unwrap();
    let out = run.wait_with_output().unwrap();
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(operator.status.success(), "{}", String::from_utf8_lossy(&operator.stderr));
    let seen: serde_json::Value = serde_json::from_slice(&operator.stdout).unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let r: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or("{}"))
        .unwrap_or_else(|e| panic!("{e}: {text}{}", String::from_utf8_lossy(&out.stderr)));
    let s = &r["session"];
    // The operator saw the robot on LCM, with the takeover in it.
    assert!(seen["states"].as_u64().unwrap() > 150, "{seen}");
    assert!(seen["intervention"].as_u64().unwrap() > 50 && seen["operator_source"].as_u64().unwrap() > 50, "{seen}");
    // The run followed the operator: frames with intervention, the arms at the pose.
    assert_eq!(s["faults_seen"], "none", "{r}");
    assert!(s["intervention_ticks"].as_u64().unwrap() > 400, "{r}");
    let events = s["events"].as_array().unwrap().iter().map(|e| e.as_str().unwrap().to_string()).collect::<Vec<_>>();
    assert!(events.iter().any(|e| e.contains("\"to\":\"operator\"")), "{events:?}");
    assert!(events.iter().any(|e| e.contains("\"from\":\"operator\"")), "{events:?}");
    let fin: Vec<f64> = s["final_position"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let target = [0.2, 0.4, -0.4, 0.0, 0.2, 0.0];
    let err = (0..6).map(|j| (fin[j] - target[j]).abs().max((fin[7 + j] - target[j]).abs())).fold(0.0, f64::max);
    assert!(err < 0.02, "joint error {err} to the operator's pose: {fin:?}");
    assert_eq!(s["operator_marks"], serde_json::json!(["success grasp fixed"]), "{r}");
    assert!(s["lcm_published"].as_u64().unwrap() > 300, "{r}");
    // Every message of the signed operator was admitted (takeover, ~150 commands,
    // release, mark) and none refused.
    assert!(s["lcm_accepted"].as_u64().unwrap() > 100, "{r}");
    assert_eq!(s["lcm_refused"], serde_json::json!({}), "{r}");
    // The HIL dataset: the episode the operator marked a success, with its policy and
    // operator segments, then the rest of the run, unjudged.
    assert_eq!(s["episodes_recorded"], 2, "{r}");
    let ds = record::lerobot::Dataset::open(&d.join("dataset")).unwrap();
    ds.validate().unwrap();
    let (first, second) = (&ds.episodes[0], &ds.episodes[1]);
    assert_eq!((first.meta.success, second.meta.success), (Some(true), None));
    assert_eq!(first.meta.data_source, record::DataSource::Hil);
    assert_eq!(first.meta.task, "Hand the pen over.");
    assert!(first.meta.events.iter().any(|e| e.kind == record::EpisodeEventKind::Takeover), "{:?}", first.meta.events);
    // No command stepped faster than its own joint's velocity limit, through takeover
    // and release: each joint against its limit (a gripper is slower than a shoulder).
    let settings = control::LoopConfig::default().validate().unwrap();
    let dt = settings.period_ns as f64 * 1e-9;
    let steps: Vec<f64> = s["max_joint_steps"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(steps.len(), 14, "{r}");
    for (j, step) in steps.iter().enumerate() {
        let limit = settings.limits.joint(j).velocity;
        assert!(*step <= limit * dt * (1.0 + 1e-9), "joint {j} stepped {step} rad in one tick (limit {limit} rad/s)");
    }
    let frames = ds.read_episode(0).unwrap();
    // The dataset marks exactly the takeover frames.
    assert!(frames.iter().all(|f| f.intervention == (f.source == control::Source::Operator)));
    let operator = frames.iter().filter(|f| f.intervention && f.source == control::Source::Operator).count();
    let other = frames.iter().filter(|f| !f.intervention).count();
    assert!(operator > 50 && other > 20, "{operator} operator frames, {other} others");
}
