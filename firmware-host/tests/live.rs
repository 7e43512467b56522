//! The live view of `firmware-host run` against the emulator (its rendered cameras), with
//! Foxglove's own WebSocket client (`@foxglove/ws-protocol` under Node): the joint
//! states, a camera, the session's status and the events arrive at their rates with
//! increasing timestamps; a second client that subscribes to everything and then stops
//! reading changes nothing in the run (no fault, no late recording, every frame of the
//! dataset there). The station's URDF and the arms' link transforms (forward kinematics
//! of the joint states) reach the client and the MCAP log, and compose to the twin's tool
//! poses. The emulator's own live view shows the twin: its arms, its objects, its
//! status.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::SHARED_CPU_DRIVER;

const IMAGE: usize = 64;
/// The run's length, s.
const RUN_S: f64 = 8.0;
/// How long the reading client listens, s.
const LISTEN_S: f64 = 3.0;

/// Per topic: messages, and whether log times and stamps both increase strictly.
fn increasing(v: &serde_json::Value) -> (usize, bool) {
    let ns = |key: &str| -> Vec<u128> {
        v[key].as_array().unwrap().iter().map(|x| x.as_str().unwrap().parse().unwrap()).collect()
    };
    let (log, stamp) = (ns("log_ns"), ns("stamp_ns"));
    let up = |x: &[u128]| x.windows(2).all(|w| w[0] < w[1]);
    (log.len(), up(&log) && up(&stamp) && stamp.len() == log.len())
}

/// The run without the live view (with an MCAP log, `log.mcap`); its report (the last
/// stdout line).
fn run(d: &Path, bus: &Path, rig: &Path, goal: &[f64; 14]) -> serde_json::Value {
    let cfg = d.join("run-off.toml");
    std::fs::write(
        &cfg,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"hil_collection\"\n\
             [run]\nseconds = {RUN_S}\n[motion]\nwaypoints = [{{ at_s = 4.0, position = {goal:?} }}]\n\
             [recording]\ndataset = {:?}\nmcap = {:?}\ntask = \"watch\"\n[cameras]\nrig = {rig:?}\npolicy_image_size = {IMAGE}\n",
            d.join("dataset-off"),
            d.join("log.mcap"),
        ),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_firmware-host")).args(["run", "--config"]).arg(&cfg).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap()
}

/// Frames in the dataset at `dir`, which must validate.
fn frames(dir: &Path) -> u64 {
    let ds = record::lerobot::Dataset::open(dir).unwrap();
    ds.validate().unwrap();
    ds.episodes.iter().map(|e| e.length).sum()
}

#[test]
fn foxglove_clients_see_the_run_live_and_a_stalled_one_changes_nothing() {
    let d = std::env::temp_dir().join(format!("fh-live-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let (bus, rig, mut emu) = common::camera_emulator(&d, IMAGE, "[live]\nenabled = true\nbind = \"127.0.0.1:0\"\n");
    let mut goal = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap().home.0;
    goal[0] += 0.3;
    goal[7] -= 0.3;
    // The same run without the live view: the baseline of what a client must not change.
    let baseline = run(&d, &bus, &rig, &goal);
    let base_frames = frames(&d.join("dataset-off"));
    std::fs::write(
        d.join("run.toml"),
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"hil_collection\"\n\
             [run]\nseconds = {RUN_S}\n[motion]\nwaypoints = [{{ at_s = 4.0, position = {goal:?} }}]\n\
             [recording]\ndataset = {:?}\ntask = \"watch\"\n[cameras]\nrig = {rig:?}\npolicy_image_size = {IMAGE}\n\
             [live]\nenabled = true\nbind = \"127.0.0.1:0\"\n",
            d.join("dataset"),
        ),
    )
    .unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .args(["run", "--config"])
        .arg(d.join("run.toml"))
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(d.join("run.log")).unwrap())
        .spawn()
        .unwrap();
    let log = || std::fs::read_to_string(d.join("run.log")).unwrap_or_default();
    let t0 = Instant::now();
    let url = loop {
        if let Some(url) = log().split_whitespace().find(|w| w.starts_with("ws://127.0.0.1:")) {
            break url.to_string();
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "no live view address:\n{}", log());
        std::thread::sleep(Duration::from_millis(50));
    };
    let stalled = testkit::node::live_client(&url, RUN_S, "stall", &[]);
    let emulate_log = std::fs::read_to_string(d.join("emulate.log")).unwrap();
    let twin_url =
        emulate_log.split_whitespace().find(|w| w.starts_with("ws://127.0.0.1:")).expect("the emulator's view");
    let twin_view = testkit::node::live_client(twin_url, LISTEN_S, "read", &["/tf", "/robot_description", "/session"]);
    let topics = ["/joint_states", "/camera/cam_high", "/session", "/events", "/tf", "/robot_description"];
    let reader = testkit::node::live_client(&url, LISTEN_S, "read", &topics).wait_with_output().unwrap();
    let out = run.wait_with_output().unwrap();
    let _ = stalled.wait_with_output();
    let twin_view = twin_view.wait_with_output().unwrap();
    let _ = Command::new("kill").args(["-INT", &emu.id().to_string()]).status();
    let _ = emu.wait();
    assert!(out.status.success(), "{}", log());
    let seen: serde_json::Value = serde_json::from_slice(&reader.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&reader.stderr)));
    let context = format!(
        "{:.3000}\nclient stderr: {}\nrun.log:\n{}",
        seen.to_string(),
        String::from_utf8_lossy(&reader.stderr),
        log()
    );
    for topic in topics {
        assert!(seen[topic].is_object(), "no {topic}: {context}");
    }

    // At their rates (joint states 50 Hz, the camera 30 Hz, the status 2 Hz; a loaded
    // machine may start a client late), each in order, in the MCAP log's schemas.
    for (topic, hz, schema) in [
        ("/joint_states", 50.0, "embodirsi.JointStates"),
        ("/camera/cam_high", 30.0, "foxglove.CompressedImage"),
        ("/session", 2.0, "embodirsi.SessionStatus"),
    ] {
        let (n, up) = increasing(&seen[topic]);
        // The emulator renders its cameras on the same 2 cores in CI: a low bound for them.
        let low = if topic.starts_with("/camera/") { 0.4 } else { 0.6 };
        assert!(n as f64 >= low * hz * LISTEN_S, "{topic}: {n} messages in {LISTEN_S} s\n{context}");
        assert!(n as f64 <= 1.2 * hz * LISTEN_S + 2.0, "{topic}: {n} messages in {LISTEN_S} s: not decimated");
        assert!(up, "{topic}: times out of order\n{seen}");
        assert_eq!(seen[topic]["schema"], schema);
        assert_eq!(seen[topic]["encoding"], "json");
    }
    assert_eq!(seen["/camera/cam_high"]["sample"]["format"], "jpeg");
    assert_eq!(seen["/joint_states"]["sample"]["position"].as_array().unwrap().len(), 14);
    let status = &seen["/session"]["sample"];
    assert!(["policy", "hold"].contains(&status["source"].as_str().unwrap()), "{status}");
    assert_eq!(status["faults"], "none", "{status}");
    // The arms: the URDF (again every second) and every link's transform with each joint
    // state.
    let urdf = seen["/robot_description"]["sample"]["data"].as_str().unwrap_or_default();
    assert_eq!(seen["/robot_description"]["schema"], "std_msgs/String");
    assert!(urdf.contains("<robot name=\"embodirsi_piper_station\">") && urdf.contains("\"right/tcp\""), "{urdf:.300}");
    let described = seen["/robot_description"]["log_ns"].as_array().unwrap().len() as f64;
    assert!((0.5 * LISTEN_S..=LISTEN_S + 2.0).contains(&described), "{described} descriptions in {LISTEN_S} s");
    let tf = seen["/tf"]["log_ns"].as_array().unwrap().len() as f64;
    assert!(tf >= 0.6 * 50.0 * LISTEN_S, "{tf} /tf messages in {LISTEN_S} s");
    let tcp =
        seen["/tf"]["sample"]["transforms"].as_array().unwrap().iter().find(|t| t["child_frame_id"] == "right/tcp");
    assert_eq!(tcp.map(|t| &t["parent_frame_id"]), Some(&"right/link6".into()), "{}", seen["/tf"]["sample"]);

    // The run did as the same run without the live view did: no fault, the same frames
    // in the dataset and as many camera rows, within five 20 ms steps: the two runs are
    // separate processes, and when the cameras' first frames arrive (recording waits for
    // them) varies by that much on a loaded 2-core machine (383 against 380 seen). A
    // client that held the worker up would cost far more over 8 s.
    let r: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    let (s, b) = (&r["session"], &baseline["session"]);
    assert_eq!((&s["faults_seen"], &b["faults_seen"]), (&"none".into(), &"none".into()), "{r}");
    assert!(s["live"]["published"].as_u64().unwrap() > 0, "{r}");
    let live_frames = frames(&d.join("dataset"));
    assert!(live_frames.abs_diff(base_frames) <= 5, "{live_frames} frames with the clients, {base_frames} without");
    let recorded = |x: &serde_json::Value| x["cameras"]["recorded_frames"].as_u64().unwrap();
    assert!(recorded(s).abs_diff(recorded(b)) <= 5, "camera rows {} against {}", recorded(s), recorded(b));
    // The terminal's status line, every 5 s by default.
    let lines: Vec<String> = log().lines().filter(|l| l.starts_with("status: ")).map(String::from).collect();
    assert!(lines.len() >= 2 && lines.iter().all(|l| l.contains("| faults none |")), "{lines:?}");
    arms_in_the_log(&d.join("log.mcap"));
    the_emulators_view(&twin_view);
    eprintln!(
        "live: {} / late ticks {} (without the live view {}) / frames {live_frames} ({base_frames})",
        s["live"], s["late_ticks"], b["late_ticks"]
    );
    std::fs::remove_dir_all(&d).unwrap();
}

/// The MCAP log holds the station's URDF once and the arms' links at 50 Hz; composed
/// from `world`, the links put each tool where the twin's forward kinematics does for the
/// joint state logged at the same time.
fn arms_in_the_log(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    let (mut joints, mut frames, mut urdfs) = (std::collections::BTreeMap::new(), Vec::new(), 0);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        match m.channel.topic.as_str() {
            "/joint_states" => {
                joints.insert(m.log_time, v["position"].clone());
            }
            "/tf" => frames.push((m.log_time, v)),
            "/robot_description" => urdfs += 1,
            _ => {}
        }
    }
    assert_eq!(urdfs, 1);
    let span_s = (frames.last().unwrap().0 - frames[0].0) as f64 * 1e-9;
    assert!((frames.len() as f64 - 50.0 * span_s).abs() <= 2.0, "{} /tf messages over {span_s} s", frames.len());
    let station = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap();
    let mut worst: f64 = 0.0;
    for (time, v) in &frames {
        let q: Vec<f64> = serde_json::from_value(joints[time].clone()).unwrap();
        let q = control::JointVector(q.try_into().unwrap());
        let mut poses = std::collections::BTreeMap::from([("world".to_string(), nalgebra::Isometry3::identity())]);
        for t in v["transforms"].as_array().unwrap() {
            let f = |o: &serde_json::Value, k: &str| o[k].as_f64().unwrap();
            let (tr, r) = (&t["translation"], &t["rotation"]);
            let pose = nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::new(f(tr, "x"), f(tr, "y"), f(tr, "z")),
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    f(r, "w"),
                    f(r, "x"),
                    f(r, "y"),
                    f(r, "z"),
                )),
            );
            let parent = poses[t["parent_frame_id"].as_str().unwrap()];
            poses.insert(t["child_frame_id"].as_str().unwrap().to_string(), parent * pose);
        }
        for arm in control::Arm::BOTH {
            let fk = station.model.forward_kinematics(&sim_twin::Station::arm_joints(&q, arm), q.arm(arm)[6]);
            let side = if arm == control::Arm::Left { "left" } else { "right" };
            let d = (poses[&format!("{side}/tcp")].translation.vector
                - (station.mount(arm) * fk.tcp).translation.vector)
                .norm();
            worst = worst.max(d);
        }
    }
    assert!(worst < 1e-6, "a logged tool frame is {worst:e} m off the twin's forward kinematics");
}

/// The emulator's view: the twin's arms and objects on `/tf` (at 50 Hz each), its URDF,
/// its status.
fn the_emulators_view(out: &std::process::Output) {
    let seen: serde_json::Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    let tf = seen["/tf"]["log_ns"].as_array().unwrap().len() as f64;
    assert!(tf >= 0.6 * 2.0 * 50.0 * LISTEN_S, "{tf} /tf messages from the emulator in {LISTEN_S} s");
    assert!(seen["/robot_description"]["sample"]["data"].as_str().unwrap_or_default().contains("\"left/tcp\""));
    assert_eq!(seen["/session"]["sample"]["source"], "twin", "{}", seen["/session"]);
}
