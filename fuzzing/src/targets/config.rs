//! The robot process's and the emulator's config files (TOML), parsed and checked as
//! `firmware-host run` and `emulate` do before anything is opened or enabled.

use std::path::Path;

use firmware_host::config::{EmulateConfig, RunConfig};

/// TOML text; the first byte picks the run (even) or emulator (odd) config. Paths in it
/// resolve from the repository root, as the example configs expect.
pub fn run_config(data: &[u8]) {
    static ROOT: std::sync::Once = std::sync::Once::new();
    ROOT.call_once(|| {
        std::env::set_current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("..")).expect("the repository exists");
    });
    let Some((which, text)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(text) else { return };
    if which % 2 == 0 {
        let _ = RunConfig::from_toml_str(text, Path::new("run.toml"));
    } else {
        let _ = EmulateConfig::from_toml_str(text, Path::new("emulate.toml"));
    }
}
