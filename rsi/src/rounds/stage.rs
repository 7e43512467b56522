//! Resumable stages: every stage writes its artifacts into its own folder and, last, a
//! `manifest.json` with the stage's key (its settings and the manifests of what it was
//! built from), its result and the build of this program that made it. A rerun skips a
//! stage whose manifest is there with the same key and the same build, and redoes the
//! earliest one that is missing, unfinished or stale; since keys chain, everything after
//! it is redone too. A stage another build made is stale by default, since keys name
//! settings and inputs, not the code that turned them into artifacts: an upgraded binary
//! would otherwise mix its stages with the old one's in one report. With
//! [`OtherBuilds::Reuse`] (`--reuse-other-builds`) such stages are kept, and each reuse
//! says which build made it. The manifest also records how long the stage took
//! (`wall_s`, `cpu_s`: this process's CPU seconds, all threads), outside the key, so a
//! finished job shows where its time went.

use std::io::Read;
use std::path::Path;
use std::sync::OnceLock;

use anyhow::{Context, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// The manifest file of a stage folder.
pub const MANIFEST: &str = "manifest.json";

/// FNV-1a, 64 bit: stable across Rust versions and platforms, unlike `std`'s hasher.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

/// A stable 64-bit FNV-1a digest of a key's JSON (for chaining keys). The JSON is a
/// `serde_json::Value`'s, whose objects list their fields sorted.
pub fn digest(key: &impl Serialize) -> String {
    let mut h = Fnv::new();
    h.update(key_json(key).to_string().as_bytes());
    h.hex()
}

/// A key as JSON. Keys are plain records of numbers, strings and sequences, which
/// always serialize; were one not to, the error text stands in for it (and can match no
/// stored key).
fn key_json(key: &impl Serialize) -> serde_json::Value {
    serde_json::to_value(key).unwrap_or_else(|e| serde_json::Value::String(format!("unserializable key: {e}")))
}

/// A stable digest of a file's bytes (a checkpoint's weights), so that a stage keyed on
/// it is redone exactly when the file changed.
pub fn file_digest(path: &Path) -> Result<String> {
    let mut file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut h = Fnv::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).with_context(|| format!("reading {}", path.display()))?;
        if n == 0 {
            return Ok(h.hex());
        }
        h.update(&buf[..n]);
    }
}

/// The build of this program that made a stage.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Build {
    /// The `rsi` crate's version.
    pub version: String,
    /// Digest of the running executable's bytes ([`file_digest`]): any change of our code,
    /// a dependency, the compiler or the profile gives another one. `unknown` where the
    /// executable cannot be read; two such builds then compare by version alone.
    pub executable: String,
}

impl Build {
    /// This process's build (the executable is read once: 0.45 s for our 237 MB release binary).
    pub fn current() -> &'static Build {
        static CURRENT: OnceLock<Build> = OnceLock::new();
        CURRENT.get_or_init(|| Build {
            version: env!("CARGO_PKG_VERSION").to_owned(),
            executable: std::env::current_exe()
                .ok()
                .and_then(|p| file_digest(&p).ok())
                .unwrap_or_else(|| "unknown".to_owned()),
        })
    }
}

impl std::fmt::Display for Build {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "version {}, executable {}", self.version, self.executable)
    }
}

/// What to do with a stage that another build made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OtherBuilds {
    /// Redo it (the default: its code may have changed).
    #[default]
    Redo,
    /// Keep it, as if this build had made it (for a change known to leave it as it is).
    Reuse,
}

/// How a stage came to be.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Made now.
    Done,
    /// Reused, made by this build.
    Reused,
    /// Reused under [`OtherBuilds::Reuse`], made by another build (`None`: a manifest from
    /// before builds were recorded).
    ReusedFromOtherBuild(Option<Build>),
}

impl Outcome {
    /// Whether the stage's artifacts were there already.
    pub fn reused(&self) -> bool {
        !matches!(self, Outcome::Done)
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Outcome::Done => write!(f, "done"),
            Outcome::Reused => write!(f, "reused"),
            Outcome::ReusedFromOtherBuild(Some(b)) => write!(f, "reused, made by another build ({b})"),
            Outcome::ReusedFromOtherBuild(None) => write!(f, "reused, made by a build that did not record itself"),
        }
    }
}

/// Runs `body` in `dir` unless a valid manifest with `key` is there (made by this build,
/// or by any under [`OtherBuilds::Reuse`]); returns the result and how it came to be.
pub fn stage<T: Serialize + DeserializeOwned>(
    dir: &Path,
    key: &impl Serialize,
    other_builds: OtherBuilds,
    body: impl FnOnce(&Path) -> Result<T>,
) -> Result<(T, Outcome)> {
    let manifest = dir.join(MANIFEST);
    let key = &key_json(key);
    let current = Build::current();
    if let Ok(text) = std::fs::read_to_string(&manifest)
        && let Ok(stored) = serde_json::from_str::<serde_json::Value>(&text)
        && stored.get("key") == Some(key)
        && let Some(result) = stored.get("result")
        && let Ok(result) = serde_json::from_value::<T>(result.clone())
    {
        let made_by = stored.get("build").and_then(|b| serde_json::from_value::<Build>(b.clone()).ok());
        if made_by.as_ref() == Some(current) {
            return Ok((result, Outcome::Reused));
        }
        if other_builds == OtherBuilds::Reuse {
            return Ok((result, Outcome::ReusedFromOtherBuild(made_by)));
        }
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("clearing the stale stage {}", dir.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (wall_start, cpu_start) = (std::time::Instant::now(), control::cpu_time::cpu_seconds(libc::RUSAGE_SELF));
    let result = body(dir)?;
    let wall_s = wall_start.elapsed().as_secs_f64();
    let cpu_s = control::cpu_time::cpu_seconds(libc::RUSAGE_SELF) - cpu_start;
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "key": key, "result": result, "build": current, "wall_s": wall_s, "cpu_s": cpu_s,
    }))?;
    let tmp = dir.join(".manifest.json.tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &manifest).with_context(|| format!("writing {}", manifest.display()))?;
    Ok((result, Outcome::Done))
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
        let redo = OtherBuilds::Redo;
        let k1 = serde_json::json!({"n": 1});
        assert_eq!(stage(&d, &k1, redo, body).unwrap(), (7, Outcome::Done));
        let stored: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(MANIFEST)).unwrap()).unwrap();
        assert!(stored["wall_s"].as_f64().is_some_and(|s| s >= 0.0), "{stored}");
        assert!(stored["cpu_s"].as_f64().is_some(), "{stored}");
        assert_eq!(stage(&d, &k1, redo, body).unwrap(), (7, Outcome::Reused));
        assert_eq!(runs.get(), 1);
        assert_eq!(stage(&d, &serde_json::json!({"n": 2}), redo, body).unwrap(), (7, Outcome::Done));
        assert_eq!(runs.get(), 2);
        // An unfinished stage (no manifest) is redone from scratch.
        std::fs::remove_file(d.join(MANIFEST)).unwrap();
        std::fs::write(d.join("half-written"), "").unwrap();
        assert_eq!(stage(&d, &serde_json::json!({"n": 2}), redo, body).unwrap(), (7, Outcome::Done));
        assert!(!d.join("half-written").exists());
        assert_ne!(digest(&k1), digest(&serde_json::json!({"n": 2})));
    }

    /// Rewrites the stage's manifest as if `build` (or, with `None`, a build from before
    /// builds were recorded) had made it.
    fn made_by(d: &Path, build: Option<serde_json::Value>) {
        let mut stored: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(MANIFEST)).unwrap()).unwrap();
        match build {
            Some(b) => stored["build"] = b,
            None => {
                stored.as_object_mut().unwrap().remove("build");
            }
        }
        std::fs::write(d.join(MANIFEST), stored.to_string()).unwrap();
    }

    #[test]
    fn a_stage_another_build_made_is_redone_unless_other_builds_are_reused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("s");
        let runs = std::cell::Cell::new(0);
        let body = |_: &Path| -> Result<u32> {
            runs.set(runs.get() + 1);
            Ok(runs.get())
        };
        let key = serde_json::json!({"n": 1});
        assert_eq!(stage(&d, &key, OtherBuilds::Redo, body).unwrap(), (1, Outcome::Done));
        let stored: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join(MANIFEST)).unwrap()).unwrap();
        assert_eq!(stored["build"], serde_json::json!(Build::current()));
        assert_ne!(Build::current().executable, "unknown", "the test binary is readable");

        let other = Build { version: "0.0.9".into(), executable: "0123456789abcdef".into() };
        made_by(&d, Some(serde_json::json!(other)));
        assert_eq!(stage(&d, &key, OtherBuilds::Reuse, body).unwrap(), (1, Outcome::ReusedFromOtherBuild(Some(other))));
        assert_eq!(stage(&d, &key, OtherBuilds::Redo, body).unwrap(), (2, Outcome::Done));
        // Redone, the stage is this build's again.
        assert_eq!(stage(&d, &key, OtherBuilds::Redo, body).unwrap(), (2, Outcome::Reused));

        // Manifests from before builds were recorded count as another build's.
        made_by(&d, None);
        let e = stage(&d, &key, OtherBuilds::Reuse, body).unwrap();
        assert_eq!(e, (2, Outcome::ReusedFromOtherBuild(None)));
        assert!(e.1.to_string().contains("did not record"), "{}", e.1);
        assert_eq!(stage(&d, &key, OtherBuilds::Redo, body).unwrap(), (3, Outcome::Done));
    }

    #[test]
    fn file_digests_stream_and_match_the_key_digest_of_the_same_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        // More than one read buffer, so the streaming path joins chunks.
        let bytes: Vec<u8> = (0..(3 << 20) + 17).map(|i: u32| (i % 251) as u8).collect();
        std::fs::write(&p, &bytes).unwrap();
        let mut h = Fnv::new();
        h.update(&bytes);
        assert_eq!(file_digest(&p).unwrap(), h.hex());
        std::fs::write(&p, "{}").unwrap();
        assert_eq!(file_digest(&p).unwrap(), digest(&serde_json::json!({})));
        assert!(file_digest(&dir.path().join("missing")).is_err());
    }
}
