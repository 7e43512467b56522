//! `embodirsi sim --live`: Foxglove's own WebSocket client (`@foxglove/ws-protocol` under
//! Node) sees the twin's joint states, `cam_high`, the objects' transforms and the status
//! at their rates, in order, while the run is paced to real time; and the run is the one
//! without the live view, bit for bit (the same final state hash). `embodirsi eval --live`
//! shows one episode at a time (the arms, the objects, the trial) and writes the report
//! the evaluation without it writes, byte for byte.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn exe() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodirsi"))
}

/// The live view's address, once the command has printed it into `log`.
fn live_address(log: &std::path::Path) -> String {
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(url) = text.split_whitespace().find(|w| w.starts_with("ws://127.0.0.1:")) {
            return url.to_string();
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no live view address: {text}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn state_hash(stdout: &[u8]) -> serde_json::Value {
    let text = String::from_utf8_lossy(stdout);
    let r: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    r["state_hash"].clone()
}

#[test]
fn a_foxglove_client_watches_the_twin_and_the_run_stays_bit_identical() {
    let d = tempfile::tempdir().unwrap();
    // Paced to real time; longer than the client reads, since Node may start late.
    let args = ["sim", "--scene", "s1", "--seed", "3", "--seconds", "7"];
    let plain = exe().args(args).output().unwrap();
    assert!(plain.status.success(), "{}", String::from_utf8_lossy(&plain.stderr));

    let log = d.path().join("live.log");
    let run = exe()
        .args(args)
        .args(["--live", "--live-bind", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let url = live_address(&log);
    let topics = ["/joint_states", "/camera/cam_high", "/tf", "/session", "/robot_description"];
    let seconds = 3.0;
    let client = testkit::node::live_client(&url, seconds, "read", &topics).wait_with_output().unwrap();
    let out = run.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", std::fs::read_to_string(&log).unwrap_or_default());
    let seen: serde_json::Value = serde_json::from_slice(&client.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&client.stderr)));
    let log_ns = |topic: &str| -> Vec<u128> {
        seen[topic]["log_ns"].as_array().unwrap().iter().map(|x| x.as_str().unwrap().parse().unwrap()).collect()
    };
    // The rates over the loop time the client saw: on a loaded machine it connects late
    // and the run may end before its `seconds` are up (CI saw 1.9 s of the 3).
    let states = log_ns("/joint_states");
    let window = (states.last().unwrap_or(&0) - states.first().unwrap_or(&0)) as f64 * 1e-9 + 0.02;
    assert!(window >= 1.0, "the client saw {window} s of the run: {seen:.500}");
    // `/tf`: the arms' links with each joint state and the objects every policy step, two
    // messages at the same loop time.
    for (topic, hz) in [("/joint_states", 50.0), ("/camera/cam_high", 50.0 / 3.0), ("/tf", 100.0), ("/session", 2.0)] {
        let log_ns = log_ns(topic);
        let n = log_ns.len() as f64;
        assert!(
            n >= (0.6 * hz * window).floor() && n <= 1.3 * hz * window + 2.0,
            "{topic}: {n} in {window} s: {seen:.500}"
        );
        let same_time = usize::from(topic == "/tf");
        assert!(log_ns.windows(2).all(|w| w[0] < w[1] + same_time as u128), "{topic}: out of order");
    }
    assert_eq!(seen["/camera/cam_high"]["sample"]["format"], "png");
    assert!(seen["/tf"]["sample"]["transforms"].as_array().unwrap().len() >= 2);
    let urdf = seen["/robot_description"]["sample"]["data"].as_str().unwrap_or_default();
    assert!(urdf.contains("\"left/link6\""), "no station URDF: {urdf:.200}");
    assert_eq!(state_hash(&out.stdout), state_hash(&plain.stdout), "the live view changes nothing in the twin");
}

#[test]
fn eval_live_shows_an_episode_and_reports_as_without_it() {
    let d = tempfile::tempdir().unwrap();
    let ckpt = testkit::tiny::tiny_checkpoint(d.path());
    let eval = |out: &str, live: bool, log: &std::path::Path| {
        let mut cmd = exe();
        cmd.args(["eval", "--scene", "s3", "--task", "S3-2", "--episodes", "3", "--max-seconds", "2"])
            .args(["--image-size", "32", "--threads", "2", "--policy"])
            .arg(&ckpt)
            .arg("--out")
            .arg(d.path().join(out));
        if live {
            // The first episode waits for the client: a loaded machine starts Node slowly.
            cmd.args(["--live", "--live-bind", "127.0.0.1:0", "--live-wait", "60"]);
        }
        cmd.stdout(Stdio::null()).stderr(std::fs::File::create(log).unwrap()).spawn().unwrap()
    };
    let plain = eval("plain", false, &d.path().join("plain.log")).wait().unwrap();
    assert!(plain.success());
    let log = d.path().join("live.log");
    let run = eval("live", true, &log);
    let url = live_address(&log);
    let topics = ["/tf", "/session", "/robot_description"];
    let client = testkit::node::live_client(&url, 1.5, "read", &topics).wait_with_output().unwrap();
    let status = run.wait_with_output().unwrap().status;
    assert!(status.success(), "{}", std::fs::read_to_string(&log).unwrap_or_default());
    let seen: serde_json::Value = serde_json::from_slice(&client.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&client.stderr)));
    // In real time: the arms and the objects every 20 ms (two messages), not a burst.
    let tf = seen["/tf"]["log_ns"].as_array().map_or(0, |a| a.len());
    assert!((40..=2 * 75 + 4).contains(&tf), "{tf} /tf messages in 1.5 s: {seen:.600}");
    let trial = seen["/session"]["sample"]["trial"].as_str().unwrap_or_default();
    assert!(trial.starts_with("S3-2 #"), "{}", seen["/session"]);
    assert!(seen["/robot_description"]["sample"]["data"].as_str().unwrap_or_default().contains("right/link6"));
    let report = |out: &str| std::fs::read_to_string(d.path().join(out).join("report.json")).unwrap();
    assert_eq!(report("live"), report("plain"), "the live view changed the evaluation");
}
