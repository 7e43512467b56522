//! `firmware-host probe` against `firmware-host emulate`: a healthy station reads ready;
//! each cause the emulator can produce (an e-stop, a joint reading beyond its limit, an
//! arm that sends nothing, a missing leader arm) is named in the table; and the emulator,
//! which counts every frame that reaches it, received no enable, mode, stop or motion
//! frame, only the firmware queries.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use firmware_host::can::candump;
use firmware_host::protocol;

/// The emulator on `d/bus`, with a leader arm on the right bus only.
fn emulator(d: &Path) -> Child {
    let rest = "[0.0, 0.5, -0.5, 0.0, 0.2, 0.0, 0.5]";
    let config = format!(
        "[bus]\ntransport = \"emulated\"\nemulated_dir = {:?}\n[twin]\nscene = \"s1\"\n\
         [emulator]\nleaders = [{{ at_s = 0.0, arm = \"right\", position = {rest} }}]\n",
        d.join("bus")
    );
    std::fs::write(d.join("emulate.toml"), config).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .args(["emulate", "--config"])
        .arg(d.join("emulate.toml"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    for _ in 0..250 {
        if d.join("bus/can1.dev").exists() && d.join("bus/emulator.ctl").exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

/// The run config the probe reads. Staleness budgets are loose: the emulator, the probe
/// and other tests share the CI machine's 2 cores (a late frame there is the machine).
fn run_config(d: &Path, leaders: bool) -> PathBuf {
    let path = d.join(format!("run-{leaders}.toml"));
    let text = format!(
        "[bus]\ntransport = \"emulated\"\nemulated_dir = {:?}\n[driver]\nstale_after_ns = 200000000\n\
         status_stale_after_ns = 500000000\n[operator]\nleader_arms = {leaders}\n",
        d.join("bus")
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// Runs the probe; returns its exit success, its table and its JSON report.
fn probe(d: &Path, config: &Path, record: Option<&Path>) -> (bool, String, serde_json::Value) {
    let report = d.join("report.json");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_firmware-host"));
    cmd.args(["probe", "--seconds", "1", "--config"]).arg(config).arg("--report").arg(&report);
    if let Some(r) = record {
        cmd.arg("--record").arg(r);
    }
    let out = cmd.output().unwrap();
    let table = String::from_utf8_lossy(&out.stdout).into_owned();
    // A station that is not ready is a verdict on stdout, not an error.
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));
    let json = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    (out.status.success(), table, json)
}

/// The status and detail of `arm`'s `check` in a report.
fn row(report: &serde_json::Value, arm: &str, check: &str) -> (String, String) {
    let rows = report["checks"].as_array().unwrap();
    let r = rows.iter().find(|r| r["arm"] == arm && r["check"] == check).unwrap_or_else(|| panic!("no {arm} {check}"));
    (r["status"].as_str().unwrap().to_string(), r["detail"].as_str().unwrap().to_string())
}

fn inject(d: &Path, words: &str) {
    let out = Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .args(["inject", "--dir"])
        .arg(d.join("bus"))
        .args(words.split(' '))
        .output()
        .unwrap();
    assert!(out.status.success(), "inject {words}: {}", String::from_utf8_lossy(&out.stderr));
    // The emulator reads its commands every 2 ms step.
    std::thread::sleep(Duration::from_millis(100));
}

#[test]
fn the_probe_names_what_is_not_ready_and_never_commands_the_arms() {
    let d = std::env::temp_dir().join(format!("fh-probe-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let mut emu = emulator(&d);
    let (plain, with_leaders) = (run_config(&d, false), run_config(&d, true));

    // A healthy station, without leader arms configured: ready, with both firmware versions.
    let record = d.join("probe.candump");
    let (ok, table, report) = probe(&d, &plain, Some(&record));
    assert!(ok && table.contains("station ready"), "{table}");
    assert_eq!(report["firmware"], serde_json::json!(["S-V1.8-5", "S-V1.8-5"]), "{table}");
    let (status, detail) = row(&report, "left", "feedback");
    assert!(status == "ready" && detail.contains("joints") && detail.contains("Hz"), "{detail}");
    // The record replays: every frame decodes, and the frames the probe sent are its
    // firmware queries (the right bus also carries the leader's control frames).
    let frames = candump::parse(&std::fs::read_to_string(&record).unwrap()).unwrap();
    assert!(frames.len() > 1000, "{} frames recorded", frames.len());
    let is_query = |f: &&candump::LoggedFrame| {
        f.frame.id() == protocol::id::FIRMWARE_READ && f.frame.data() == protocol::FIRMWARE_QUERY
    };
    let queries = frames.iter().filter(is_query).count() as u64;
    let sent: u64 = report["queries_sent"].as_array().unwrap().iter().map(|q| q.as_u64().unwrap()).sum();
    assert!(queries >= 2 && queries == sent, "{queries} queries recorded, {sent} sent");
    for f in &frames {
        assert!(protocol::decode(&f.frame).is_ok(), "{:?}", f.frame);
    }
    let leader = frames.iter().filter(|f| matches!(protocol::decode(&f.frame), Ok(Some(m)) if m.commands_the_arm()));
    assert!(leader.clone().all(|f| f.interface == "can1") && leader.count() > 100);

    // With leader arms configured, the missing left leader is named.
    let (ok, table, report) = probe(&d, &with_leaders, None);
    assert!(!ok && table.contains("left leader"), "{table}");
    assert_eq!(row(&report, "right", "leader").0, "ready", "{table}");
    assert!(row(&report, "left", "leader").1.contains("no leader frames"), "{table}");

    // An e-stop on the right, the left elbow reading beyond its limit.
    inject(&d, "estop right");
    inject(&d, "joint_offset left 3 3.5");
    let (ok, table, report) = probe(&d, &plain, None);
    assert!(!ok, "{table}");
    let (status, detail) = row(&report, "right", "status");
    assert!(status == "not_ready" && detail.contains("e-stop"), "{table}");
    let (status, detail) = row(&report, "left", "joints");
    assert!(status == "not_ready" && detail.contains("elbow 3.500 outside"), "{table}");
    assert_eq!(row(&report, "left", "status").0, "ready", "{table}");
    assert_eq!(row(&report, "right", "joints").0, "ready", "{table}");
    assert!(table.contains("station NOT READY (left joints, right status)"), "{table}");

    // The left arm goes silent.
    inject(&d, "silent_arm left");
    let (ok, table, report) = probe(&d, &plain, None);
    assert!(!ok, "{table}");
    assert!(row(&report, "left", "feedback").1.contains("no frames"), "{table}");
    assert_eq!(row(&report, "left", "firmware").0, "warning", "{table}");
    assert_eq!(row(&report, "right", "feedback").0, "ready", "{table}");

    // Nothing the probe sent moved, enabled, stopped or configured an arm.
    let _ = Command::new("kill").args(["-INT", &emu.id().to_string()]).status();
    let out = exit_report(&mut emu);
    let stats = &out["stats"];
    assert_eq!(stats["commands_rx"], serde_json::json!([0, 0]), "{stats}");
    let asked = stats["firmware_queries"].as_array().unwrap();
    assert!(asked.iter().all(|q| q.as_u64().unwrap() >= 4), "{stats}");
    let _ = std::fs::remove_dir_all(&d);
}

/// The JSON report the emulator prints when it stops (waits up to 10 s for it).
fn exit_report(emu: &mut Child) -> serde_json::Value {
    for _ in 0..500 {
        if emu.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = emu.kill();
    let mut text = String::new();
    std::io::Read::read_to_string(emu.stdout.as_mut().unwrap(), &mut text).unwrap();
    serde_json::from_str(text.lines().last().unwrap_or_default()).unwrap_or_else(|e| panic!("{e}: {text}"))
}

#[test]
fn a_probe_without_an_emulator_says_so() {
    let d = std::env::temp_dir().join(format!("fh-probe-none-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let (ok, table, _) = probe(&d, &run_config(&d, false), None);
    assert!(!ok && table.contains("left feedback, left joints, left status, right feedback"), "{table}");
    assert!(table.contains("no frames in"), "{table}");
    let _ = std::fs::remove_dir_all(&d);
}
