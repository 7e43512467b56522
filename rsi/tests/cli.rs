//! The `embodirsi` binary: help, bad input named clearly, and the benchmark's JSON line.

use std::process::Command;

fn embodirsi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodirsi"))
}

fn write_config(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("embodirsi-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn help_documents_every_bench_loop_flag() {
    let out = embodirsi().args(["bench", "loop", "--help"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in ["--rate", "--seconds", "--spin-us", "--config", "--lock-memory", "--fifo-priority", "--cpu", "--check"]
    {
        assert!(text.contains(flag), "--help lacks {flag}:\n{text}");
    }
}

#[test]
fn an_invalid_rate_is_named() {
    let out = embodirsi().args(["bench", "loop", "--rate", "0", "--seconds", "0.1"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("rate_hz") && err.contains("--rate"), "{err}");
}

#[test]
fn an_unknown_config_field_is_named_with_the_file() {
    let path = write_config("unknown.toml", "rate_hz = 500.0\n[watchdog.policy]\nhold_s = 0.1\nstop_after_s = 1.0\n");
    let out = embodirsi().args(["bench", "loop", "--seconds", "0.1", "--config"]).arg(&path).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("hold_s") && err.contains("unknown.toml"), "{err}");
}

#[test]
fn limits_with_min_above_max_are_named() {
    let path = write_config(
        "limits.toml",
        "[limits.right.wrist_angle]\nmin = 1.0\nmax = -1.0\nvelocity = 2.0\nacceleration = 5.0\n",
    );
    let out = embodirsi().args(["bench", "loop", "--seconds", "0.1", "--config"]).arg(&path).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("limits.right.wrist_angle: min (1) is greater than max (-1)"), "{err}");
}

#[test]
fn bench_loop_prints_a_table_and_a_json_last_line() {
    let out = embodirsi().args(["bench", "loop", "--rate", "1000", "--seconds", "0.2"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("period error p99 (us)"));
    let last = text.lines().last().unwrap();
    let json: serde_json::Value = serde_json::from_str(last).unwrap();
    assert_eq!(json["rate_hz"], 1000.0);
    for side in ["realtime", "baseline"] {
        assert_eq!(json[side]["ticks"], 200);
        assert!(json[side]["p99_period_error_us"].as_f64().unwrap() >= 0.0);
    }
    assert!(json["p99_period_error_ratio"].as_f64().unwrap() > 0.0);
}
