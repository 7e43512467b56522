//! The project's Node.js modules, each a folder under `target/` made on first use with
//! the npm packages a test needs, so that tests need nothing installed by hand (Node.js
//! and npm themselves come from `scripts/system-deps.sh`). Concurrent tests wait on a
//! file lock while one of them installs.
//!
//! - `js-foxglove`: `@foxglove/ws-protocol` (Foxglove's own WebSocket protocol client)
//!   and `ws`, the live view's test client.

use std::path::PathBuf;
use std::process::{Command, Stdio};

use crate::python::target_dir;

/// The folder `target/NAME` with `packages` installed by npm (`NAME/node_modules`);
/// `probe` is a module name that resolves once they are. Panics with npm's failure.
pub fn modules(name: &str, packages: &[&str], probe: &str) -> PathBuf {
    let dir = target_dir().join(name);
    let ready = || {
        Command::new("node")
            .arg("-e")
            .arg(format!("require.resolve({probe:?})"))
            .current_dir(&dir)
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if dir.exists() && ready() {
        return dir;
    }
    std::fs::create_dir_all(&dir).expect("target/ can be created");
    let lock = std::fs::File::create(target_dir().join(format!("{name}.lock"))).expect("the lock file can be created");
    lock.lock().expect("the lock can be taken");
    if !ready() {
        let installed = Command::new("npm")
            .args(["install", "--no-audit", "--no-fund", "--silent", "--prefix"])
            .arg(&dir)
            .args(packages)
            .status()
            .is_ok_and(|s| s.success());
        assert!(installed, "npm could not install {packages:?} into {} (are node and npm installed?)", dir.display());
        assert!(ready(), "{probe:?} does not resolve in {} after installing {packages:?}", dir.display());
    }
    let _ = lock.unlock();
    dir
}

/// Starts Foxglove's WebSocket client (`testkit/js/live_client.js`, `@foxglove/ws-protocol`
/// under Node) on `url` for `seconds`: `mode` `read` subscribes to `topics` and prints per
/// topic what arrived as JSON on stdout; `stall` subscribes to every topic and stops
/// reading.
pub fn live_client(url: &str, seconds: f64, mode: &str, topics: &[&str]) -> std::process::Child {
    let modules = foxglove_client();
    Command::new("node")
        .arg(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("js/live_client.js"))
        .args([url, &seconds.to_string(), mode])
        .args(topics)
        .env("NODE_PATH", modules.join("node_modules"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("node runs")
}

/// `@foxglove/ws-protocol` and `ws` (`target/js-foxglove`).
pub fn foxglove_client() -> PathBuf {
    modules("js-foxglove", &["@foxglove/ws-protocol@0.8", "ws@8"], "@foxglove/ws-protocol")
}
