//! The workspace's binaries for tests that run one package's binary beside another's
//! (cargo gives a test `CARGO_BIN_EXE_*` of its own package only).

use std::path::{Path, PathBuf};
use std::process::Command;

/// Binary `name` of the workspace, built in the profile of `beside` (a binary of the
/// test's own package, e.g. `env!("CARGO_BIN_EXE_firmware-host")`): `cargo test
/// --workspace` has built it there already; a test run of one package builds it now.
pub fn workspace_bin(name: &str, beside: &Path) -> PathBuf {
    let path = beside.with_file_name(name);
    if path.exists() {
        return path;
    }
    let dir = beside.parent().and_then(Path::file_name).and_then(|d| d.to_str()).unwrap_or("debug");
    let profile = if dir == "debug" { "dev" } else { dir };
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let status = Command::new(cargo)
        .args(["build", "--profile", profile, "-p", name, "--bin", name])
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."))
        .status()
        .unwrap_or_else(|e| panic!("building {name}: {e}"));
    assert!(status.success() && path.exists(), "building {name} did not make {}", path.display());
    path
}
