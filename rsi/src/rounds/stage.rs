//! Resumable stages: every stage writes its artifacts into its own folder and, last, a
//! `manifest.json` with the stage's key (its settings and the manifests of what it was
//! built from) and its result. A rerun skips a stage whose manifest is there with the
//! same key and redoes the earliest one that is missing, unfinished or stale; since keys
//! chain, everything after it is redone too. The manifest also records how long the
//! stage took (`wall_s`, `cpu_s`: this process's CPU seconds, all threads), outside the
//! key, so a finished job shows where its time went.

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// The manifest file of a stage folder.
pub const MANIFEST: &str = "manifest.json";

/// A stable 64-bit FNV-1a digest of a key's JSON (for chaining keys).
pub fn digest(value: &serde_json::Value) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in value.to_string().bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// A stable digest of a file's bytes (a checkpoint's weights), so that a stage keyed on
/// it is redone exactly when the file changed.
pub fn file_digest(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    Ok(format!("{h:016x}"))
}

/// Runs `body` in `dir` unless a valid manifest with `key` is there; returns the result
/// and whether it was reused.
pub fn stage<T: Serialize + DeserializeOwned>(
    dir: &Path,
    key: &serde_json::Value,
    body: impl FnOnce(&Path) -> Result<T>,
) -> Result<(T, bool)> {
    let manifest = dir.join(MANIFEST);
    if let Ok(text) = std::fs::read_to_string(&manifest)
        && let Ok(stored) = serde_json::from_str::<serde_json::Value>(&text)
        && stored.get("key") == Some(key)
        && let Some(result) = stored.get("result")
        && let Ok(result) = serde_json::from_value::<T>(result.clone())
    {
        return Ok((result, true));
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("clearing the stale stage {}", dir.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (wall_start, cpu_start) = (std::time::Instant::now(), crate::cpu_time::cpu_seconds(libc::RUSAGE_SELF));
    let result = body(dir)?;
    let wall_s = wall_start.elapsed().as_secs_f64();
    let cpu_s = crate::cpu_time::cpu_seconds(libc::RUSAGE_SELF) - cpu_start;
    let text = serde_json::to_string_pretty(
        &serde_json::json!({ "key": key, "result": result, "wall_s": wall_s, "cpu_s": cpu_s }),
    )?;
    let tmp = dir.join(".manifest.json.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &manifest).with_context(|| format!("writing {}", manifest.display()))?;
    Ok((result, false))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_is_reused_with_the_same_key_and_redone_with_another() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("s");
        let runs = std::cell::Cell::new(0);
        let body = |p: &Path| -> Result<u32> {
            runs.set(runs.get() + 1);
            std::fs::write(p.join("artifact"), "x")?;
            Ok(7)
        };
        let k1 = serde_json::json!({"n": 1});
        assert_eq!(stage(&d, &k1, body).unwrap(), (7, false));
        let stored: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(MANIFEST)).unwrap()).unwrap();
        assert!(stored["wall_s"].as_f64().is_some_and(|s| s >= 0.0), "{stored}");
        assert!(stored["cpu_s"].as_f64().is_some(), "{stored}");
        assert_eq!(stage(&d, &k1, body).unwrap(), (7, true));
        assert_eq!(runs.get(), 1);
        assert_eq!(stage(&d, &serde_json::json!({"n": 2}), body).unwrap(), (7, false));
        assert_eq!(runs.get(), 2);
        // An unfinished stage (no manifest) is redone from scratch.
        std::fs::remove_file(d.join(MANIFEST)).unwrap();
        std::fs::write(d.join("half-written"), "").unwrap();
        assert_eq!(stage(&d, &serde_json::json!({"n": 2}), body).unwrap(), (7, false));
        assert!(!d.join("half-written").exists());
        assert_ne!(digest(&k1), digest(&serde_json::json!({"n": 2})));
    }
}
