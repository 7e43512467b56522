//! Test support: the official LCM (python, from PyPI, which ships lcm-gen) in its own
//! virtual environment, made on first use, and a network namespace to run LCM tests in.

// Each test binary uses part of this.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The virtual environment with `lcm` (`bin/python`, `bin/lcm-gen`).
pub fn lcm_venv() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/py-lcm");
    let python = venv.join("bin/python");
    let lock = venv.with_extension("lock");
    loop {
        if python.exists()
            && Command::new(&python)
                .args(["-c", "import lcm"])
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        {
            return venv;
        }
        if std::fs::create_dir(&lock).is_ok() {
            let ok = Command::new("python3").arg("-m").arg("venv").arg(&venv).status().is_ok_and(|s| s.success())
                && Command::new(venv.join("bin/pip"))
                    .args(["install", "--quiet", "--disable-pip-version-check", "lcm"])
                    .status()
                    .is_ok_and(|s| s.success());
            let _ = std::fs::remove_dir(&lock);
            assert!(ok, "could not install lcm into {}", venv.display());
        } else {
            std::thread::sleep(Duration::from_millis(500));
        }
    }
}

/// Runs test `test` of the current test binary again inside a new user and network
/// namespace (`unshare -rn`) with multicast routed on its loopback, and checks that it
/// passed there; returns false. Inside that namespace (`FH_LCM_NETNS` set) returns true:
/// the caller then runs the body.
pub fn inside_netns(test: &str) -> bool {
    if std::env::var("FH_LCM_NETNS").is_ok() {
        return true;
    }
    let exe = std::env::current_exe().unwrap();
    let script = format!(
        "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo && \
         exec {} --exact {test} --nocapture --test-threads 1",
        exe.display()
    );
    let out = Command::new("unshare").args(["-rn", "sh", "-c", &script]).env("FH_LCM_NETNS", "1").output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success() && text.contains("1 passed"), "inside the network namespace:\n{text}");
    false
}
