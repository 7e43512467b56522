//! Test support: the official LCM (python, from PyPI, which ships lcm-gen) in its own
//! virtual environment, made on first use.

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
