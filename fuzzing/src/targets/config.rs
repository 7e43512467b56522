//! The robot process's and the emulator's config files (TOML), parsed and checked as
//! `firmware-host run` and `emulate` do before anything is opened or enabled.

use std::path::Path;

use firmware_host::campaign::plan::LoadedPlan;
use firmware_host::config::{EmulateConfig, RunConfig};

/// TOML text; the first byte picks the run (0 mod 3), emulator (1) or campaign (2) file.
/// Paths in it resolve from the repository root, as the example configs expect.
pub fn run_config(data: &[u8]) {
    static ROOT: std::sync::Once = std::sync::Once::new();
    ROOT.call_once(|| {
        std::env::set_current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("..")).expect("the repository exists");
    });
    let Some((which, text)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(text) else { return };
    match which % 3 {
        0 => drop(RunConfig::from_toml_str(text, Path::new("run.toml"))),
        1 => drop(EmulateConfig::from_toml_str(text, Path::new("emulate.toml"))),
        _ => drop(LoadedPlan::from_toml_str(text, Path::new("firmware-host/examples"))),
    }
}
