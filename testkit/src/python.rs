//! The project's Python environments, each a virtual environment under `target/` made
//! on first use with the packages a test needs (from PyPI), so that tests need nothing
//! installed by hand. Concurrent tests wait on a file lock while one of them installs.
//!
//! - `py-data`: pyarrow, pandas, mcap and Pillow, the readers our files must load with
//!   (Pillow decodes image features as LeRobot does);
//! - `py-openpi`: openpi-client (it pins numpy < 2, so it lives apart);
//! - `py-lcm`: the official LCM bindings, which ship `lcm-gen`;
//! - `py-mcp`: the official MCP SDK, the client an agent drives the supervisor with.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The workspace's `target/` folder (`CARGO_TARGET_DIR` when set).
pub fn target_dir() -> PathBuf {
    match std::env::var_os("CARGO_TARGET_DIR") {
        Some(dir) => PathBuf::from(dir),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"),
    }
}

/// The virtual environment `target/NAME`, with `packages` installed; `probe` is Python
/// code that succeeds once they are (an import). Panics with the installer's failure.
pub fn venv(name: &str, packages: &[&str], probe: &str) -> PathBuf {
    let venv = target_dir().join(name);
    let python = venv.join("bin/python");
    let ready = || {
        python.exists()
            && Command::new(&python).args(["-c", probe]).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
    };
    if ready() {
        return venv;
    }
    std::fs::create_dir_all(target_dir()).expect("target/ can be created");
    let lock_path = target_dir().join(format!("{name}.lock"));
    let lock = std::fs::File::create(&lock_path).expect("the venv lock file can be created");
    lock.lock().expect("the venv lock can be taken");
    // Another test may have made it while this one waited.
    if !ready() {
        let made = Command::new("python3").args(["-m", "venv"]).arg(&venv).status().is_ok_and(|s| s.success());
        assert!(made, "python3 -m venv {} failed (is python3 with venv installed?)", venv.display());
        let installed = Command::new(venv.join("bin/pip"))
            .args(["install", "--quiet", "--disable-pip-version-check"])
            .args(packages)
            .status()
            .is_ok_and(|s| s.success());
        assert!(installed, "pip could not install {packages:?} into {}", venv.display());
        assert!(ready(), "{probe:?} fails in {} after installing {packages:?}", venv.display());
    }
    let _ = lock.unlock();
    venv
}

/// A Python with pyarrow, pandas, mcap and Pillow (`target/py-data/bin/python`).
pub fn data_python() -> PathBuf {
    venv("py-data", &["pyarrow", "pandas", "mcap", "pillow"], "import pyarrow, pandas, mcap, PIL").join("bin/python")
}

/// A Python with openpi-client (`target/py-openpi/bin/python`).
pub fn openpi_python() -> PathBuf {
    // openpi-client imports typing_extensions without declaring it.
    venv("py-openpi", &["openpi-client", "typing_extensions"], "import openpi_client.websocket_client_policy")
        .join("bin/python")
}

/// A Python with the official MCP SDK (`mcp`: `ClientSession`, `stdio_client`), as an
/// agent drives the supervisor (`target/py-mcp/bin/python`).
pub fn mcp_python() -> PathBuf {
    venv("py-mcp", &["mcp>=2.3,<3"], "import mcp.client.stdio, mcp.shared.exceptions").join("bin/python")
}

/// The environment with the official LCM bindings (`bin/python`, `bin/lcm-gen`).
pub fn lcm_venv() -> PathBuf {
    venv("py-lcm", &["lcm"], "import lcm")
}
