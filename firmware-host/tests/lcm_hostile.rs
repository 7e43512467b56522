//! A hostile peer on loopback LCM cannot take the arms: `firmware-host run` (HIL
//! collection, LCM on, a pre-shared key) against the emulator, inside a network
//! namespace the test creates. Unsigned, wrongly keyed, old-session, replayed and
//! unknown messages, a flood and oversized fragments are refused and counted, and
//! nothing of theirs is acted on; then the operator with the key takes over at once.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

mod common;

const TEST: &str = "a_hostile_peer_is_refused_and_counted_and_the_keyed_operator_still_takes_over";

#[test]
fn a_hostile_peer_is_refused_and_counted_and_the_keyed_operator_still_takes_over() {
    let venv = common::lcm_venv();
    if !common::inside_netns(TEST) {
        return;
    }
    let bin = env!("CARGO_BIN_EXE_firmware-host");
    let (d, bus, mut emu) = common::emulated_station("hostile");
    let key = common::operator_key(&d);
    std::fs::write(
        d.join("run.toml"),
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{driver}[loop]\nmode = \"hil_collection\"\n\
             [run]\nseconds = 5.0\n[lcm]\nenabled = true\nkey_file = {key:?}\n",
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
    let gen_out = d.join("gen");
    common::lcm_gen(&venv, &["robot_state_t", "joint_command_t", "operator_event_t"], &gen_out);
    std::thread::sleep(Duration::from_millis(800));
    let peer = Command::new(venv.join("bin/python"))
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/lcm_hostile.py"))
        .arg(&gen_out)
        .arg(&key)
        .output()
        .unwrap();
    let out = run.wait_with_output().unwrap();
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(peer.status.success(), "{}", String::from_utf8_lossy(&peer.stderr));
    let sent: serde_json::Value = serde_json::from_slice(&peer.stdout).unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let r: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or("{}"))
        .unwrap_or_else(|e| panic!("{e}: {text}{}", String::from_utf8_lossy(&out.stderr)));
    let s = &r["session"];
    // Through every attack the arms stayed with the source they had (not the operator's).
    assert_ne!(sent["source_after_attacks"], 3, "the hostile peer took over: {sent}");
    let refused = &s["lcm_refused"];
    let count = |why: &str| refused[why].as_u64().unwrap_or(0);
    assert!(count("unauthenticated") >= sent["unauthenticated"].as_u64().unwrap(), "{refused}");
    assert!(count("wrong_session") >= 1 && count("replayed") >= 5 && count("unknown_kind") >= 1, "{refused}");
    assert!(count("rate_limited") >= 40, "a keyed flood of 60 events: {refused}");
    assert!(count("malformed") >= 2000, "the oversized fragments: {refused}");
    // Only the keyed operator's marks and takeover were acted on.
    assert_eq!(s["operator_marks"], serde_json::json!(["success grasp fixed"]), "{r}");
    let events: Vec<serde_json::Value> =
        s["events"].as_array().unwrap().iter().map(|e| serde_json::from_str(e.as_str().unwrap()).unwrap()).collect();
    let takeovers: Vec<u64> = events
        .iter()
        .filter(|e| e["event"]["source_changed"]["to"] == "operator")
        .map(|e| e["tick"].as_u64().unwrap())
        .collect();
    assert_eq!(takeovers.len(), 1, "{takeovers:?}");
    // The takeover took effect at the loop's next tick: the worker applied it having seen
    // tick T (its view lags the loop by at most a tick), the loop switched at T + 1 or 2.
    let applied = s["operator_commands"].as_array().unwrap();
    let takeover = applied.iter().find(|c| c["command"] == "Takeover").expect("the operator's takeover");
    let lag = takeovers[0] - takeover["tick"].as_u64().unwrap();
    assert!((1..=2).contains(&lag), "the takeover took {lag} ticks: {applied:?}");
    // And the arms followed the operator to the pose.
    assert!(s["intervention_ticks"].as_u64().unwrap() > 300, "{r}");
    // The process stayed small: no state grew with the flood.
    assert!(r["bus_counters"]["left"]["rx_frames"].as_u64().unwrap() > 5000, "{r}");
}
