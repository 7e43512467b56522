//! The check an external trainer's checkpoint gets before any skill reads it (the
//! paper's "a checkpoint loads and answers a probe observation"): the `train` job, after
//! the lab's training command exits 0, serves the checkpoint with the workflow's policy
//! server (or, without one, loads it as the built-in policy that `eval` would load) and
//! asks it for one chunk on a probe observation. It records the answer with the
//! checkpoint's fingerprint (every file's path, size and modification time), so that the
//! validator, which runs often and must not start a server each time, can tell that the
//! checkpoint it probed is the one on disk.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use policy_bridge::protocol::{Image, Observation};
use serde::{Deserialize, Serialize};
use sha2::Digest;

/// The probe's record, in the `train` skill's folder beside the checkpoint.
pub const RECORD: &str = "probe.json";
/// The most files a checkpoint's fingerprint walks (an openpi checkpoint has hundreds).
const MAX_FILES: usize = 100_000;
/// How long the probe waits for the server's one reply (a VLA's first inference
/// compiles; openpi's pi0.5 takes tens of seconds on a GPU).
const REPLY_TIMEOUT: Duration = Duration::from_secs(300);

/// What the probe found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProbeRecord {
    /// The checkpoint's fingerprint when it was probed ([`fingerprint`]).
    pub fingerprint: String,
    /// Files in the checkpoint.
    pub files: u64,
    /// Their bytes.
    pub bytes: u64,
    /// Steps of the chunk it answered with (each 14 finite joint targets).
    pub steps: usize,
    /// Whether it was served by the workflow's policy server (else loaded in process).
    pub served: bool,
    /// From the observation sent to the reply, ms.
    pub reply_ms: f64,
}

/// The checkpoint folder's fingerprint (SHA-256 over every file's relative path, size
/// and modification time, in path order), its file count and its bytes. Links are
/// followed (a trainer may link its own checkpoint folder in), but each real folder is
/// walked once, at the first path to it in name order: a `last` link beside the step it
/// names counts that step's files once.
pub fn fingerprint(dir: &Path) -> Result<(String, u64, u64), String> {
    let mut files: Vec<(String, u64, u128)> = Vec::new();
    let mut walked = std::collections::BTreeSet::new();
    let mut pending = std::collections::VecDeque::from([dir.to_path_buf()]);
    while let Some(folder) = pending.pop_front() {
        let real = std::fs::canonicalize(&folder).map_err(|e| format!("{}: {e}", folder.display()))?;
        if !walked.insert(real) {
            continue;
        }
        let mut entries = std::fs::read_dir(&folder)
            .map_err(|e| format!("{}: {e}", folder.display()))?
            .map(|e| e.map(|e| e.path()))
            .collect::<std::io::Result<Vec<_>>>()
            .map_err(|e| format!("{}: {e}", folder.display()))?;
        entries.sort();
        for path in entries {
            let meta = std::fs::metadata(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            if meta.is_dir() {
                pending.push_back(path);
                continue;
            }
            if files.len() == MAX_FILES {
                return Err(format!("{}: more than {MAX_FILES} files", dir.display()));
            }
            let relative = path.strip_prefix(dir).unwrap_or(&path).display().to_string();
            let modified = meta
                .modified()
                .ok()
                .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                .map_or(0, |d| d.as_nanos());
            files.push((relative, meta.len(), modified));
        }
    }
    if files.is_empty() {
        return Err(format!("{} holds no file", dir.display()));
    }
    files.sort();
    let mut hash = sha2::Sha256::new();
    for (path, size, modified) in &files {
        hash.update(format!("{path}\0{size}\0{modified}\n").as_bytes());
    }
    let hex: String = hash.finalize().iter().map(|b| format!("{b:02x}")).collect();
    Ok((hex, files.len() as u64, files.iter().map(|f| f.1).sum()))
}

/// The probe observation: the zero joint state and a mid-grey 224 px view of each ALOHA
/// camera, with `prompt` and a positive advantage.
fn observation(prompt: &str) -> Observation {
    let side = 224;
    let images = ["cam_high", "cam_left_wrist", "cam_right_wrist"]
        .map(|c| (c.to_string(), Image { height: side, width: side, rgb: vec![128; side * side * 3] }))
        .to_vec();
    Observation {
        state: [0.0; 14],
        images,
        prompt: prompt.into(),
        advantage: Some(true),
        episode: 0,
        step: 0,
        timestamp_ns: 0,
    }
}

/// Checks a chunk: 1..=64 steps of finite targets.
fn check_chunk(actions: &[[f32; 14]]) -> Result<usize, String> {
    if !(1..=64).contains(&actions.len()) {
        return Err(format!("a chunk of {} steps (1..=64 expected)", actions.len()));
    }
    if actions.iter().flatten().any(|v| !v.is_finite()) {
        return Err("a non-finite joint target".into());
    }
    Ok(actions.len())
}

/// Probes the checkpoint in `checkpoint`: through `server` (argv with `{checkpoint}`
/// and `{port}` to fill) or, without one, loaded as the built-in policy.
pub fn probe(checkpoint: &Path, server: Option<&[String]>, prompt: &str) -> Result<ProbeRecord, String> {
    let (fingerprint, files, bytes) = fingerprint(checkpoint)?;
    let t0 = Instant::now();
    let (steps, served) = match server {
        None => {
            // As `eval` would load it, asked as the built-in checkpoints' validator asks.
            let mut policy = learner::model::BuiltinPolicy::load(checkpoint)
                .map_err(|e| format!("{}: does not load as a built-in checkpoint: {e:#}", checkpoint.display()))?;
            let steps = crate::artifact::probe(&mut policy).map_err(|e| format!("the probe observation: {e}"))?;
            (steps, false)
        }
        Some(template) => {
            let argv: Vec<String> =
                template.iter().map(|a| a.replace("{checkpoint}", &checkpoint.display().to_string())).collect();
            let port = crate::job::free_port().map_err(|e| format!("a free port: {e}"))?.to_string();
            let mut child = crate::job::start_server(&argv, &port).map_err(|e| format!("{e:#}"))?;
            let asked = (|| {
                let url = format!("ws://127.0.0.1:{port}");
                let mut client = policy_bridge::openpi::OpenpiClient::connect(&url, None, REPLY_TIMEOUT)
                    .map_err(|e| format!("{e}"))?;
                let reply = client.infer(&observation(prompt)).map_err(|e| format!("{e}"))?;
                check_chunk(&reply.actions)
            })();
            crate::job::stop(&mut child);
            (asked.map_err(|e| format!("the policy server {}: {e}", argv.join(" ")))?, true)
        }
    };
    let reply_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok(ProbeRecord { fingerprint, files, bytes, steps, served, reply_ms })
}

/// The `train` job of an external trainer (`embodirsi workflow external-train`): runs
/// `argv`, then, if it exited 0, probes `checkpoint` and writes the record to `record`.
/// Returns the exit code: the trainer's, or 1 when the probe fails.
pub fn train_then_probe(
    argv: &[String],
    checkpoint: &Path,
    record: &Path,
    server: Option<&[String]>,
    prompt: &str,
) -> anyhow::Result<i32> {
    anyhow::ensure!(!argv.is_empty(), "external-train: no training command");
    eprintln!("external-train: {}", argv.join(" "));
    let status = Command::new(&argv[0]).args(&argv[1..]).stdin(Stdio::null()).status();
    let status = match status {
        Ok(s) => s,
        Err(e) => {
            eprintln!("external-train: cannot start {}: {e}", argv[0]);
            return Ok(127);
        }
    };
    if !status.success() {
        eprintln!("external-train: the training command ended with {status}");
        return Ok(status.code().unwrap_or(1));
    }
    match probe(checkpoint, server, prompt) {
        Ok(r) => {
            eprintln!(
                "external-train: the checkpoint answers the probe: {} steps in {:.0} ms ({} files, {} bytes){}",
                r.steps,
                r.reply_ms,
                r.files,
                r.bytes,
                if r.served { ", served by the policy server" } else { "" }
            );
            record::durable::write_atomic(record, serde_json::to_string_pretty(&r)?.as_bytes())?;
            Ok(0)
        }
        Err(e) => {
            eprintln!("external-train: the checkpoint fails its probe: {e}");
            Ok(1)
        }
    }
}

/// The validator: the checkpoint has a probe record and is the checkpoint it probed.
pub fn validate(checkpoint: &Path, record: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(record)
        .map_err(|e| format!("{}: no probe record ({e}): the job did not finish its check", record.display()))?;
    let probed: ProbeRecord = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", record.display()))?;
    let (now, files, _) = fingerprint(checkpoint)?;
    if now != probed.fingerprint {
        return Err(format!(
            "{}: changed since its probe ({files} files now, {} then): redone",
            checkpoint.display(),
            probed.files
        ));
    }
    Ok(())
}

/// The probe record of the checkpoint folder `checkpoint` (beside it).
pub fn record_path(checkpoint: &Path) -> PathBuf {
    checkpoint.parent().unwrap_or(checkpoint).join(RECORD)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fingerprint_changes_with_any_file_and_the_validator_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let ckpt = dir.path().join("policy");
        assert!(fingerprint(&ckpt).is_err());
        std::fs::create_dir_all(ckpt.join("params")).unwrap();
        assert!(fingerprint(&ckpt).unwrap_err().contains("holds no file"));
        std::fs::write(ckpt.join("params/a.bin"), b"1234").unwrap();
        std::fs::write(ckpt.join("config.json"), b"{}").unwrap();
        let (first, files, bytes) = fingerprint(&ckpt).unwrap();
        assert_eq!((files, bytes), (2, 6));
        assert_eq!(fingerprint(&ckpt).unwrap().0, first);
        let record = record_path(&ckpt);
        assert!(validate(&ckpt, &record).unwrap_err().contains("no probe record"));
        let r = ProbeRecord { fingerprint: first, files, bytes, steps: 50, served: true, reply_ms: 1.0 };
        std::fs::write(&record, serde_json::to_string(&r).unwrap()).unwrap();
        validate(&ckpt, &record).unwrap();
        std::fs::write(ckpt.join("params/a.bin"), b"12").unwrap();
        assert!(validate(&ckpt, &record).unwrap_err().contains("changed since its probe"));
    }

    #[test]
    fn a_linked_folder_counts_once_and_a_link_loop_ends() {
        let dir = tempfile::tempdir().unwrap();
        let ckpt = dir.path().join("policy");
        std::fs::create_dir_all(ckpt.join("step-1000")).unwrap();
        std::fs::write(ckpt.join("step-1000/params.bin"), b"1234").unwrap();
        let (alone, files, bytes) = fingerprint(&ckpt).unwrap();
        assert_eq!((files, bytes), (1, 4));
        // `last` sorts before `step-1000`, so the files are named through it.
        std::os::unix::fs::symlink("step-1000", ckpt.join("last")).unwrap();
        let (linked, files, bytes) = fingerprint(&ckpt).unwrap();
        assert_eq!((files, bytes), (1, 4), "the step's files once, not twice");
        assert_ne!(linked, alone, "their path changed");
        assert_eq!(fingerprint(&ckpt).unwrap().0, linked);
        std::os::unix::fs::symlink("..", ckpt.join("step-1000/up")).unwrap();
        assert_eq!(fingerprint(&ckpt).unwrap().1, 1, "a link back up is walked once");
    }

    #[test]
    fn a_chunk_must_be_finite_and_of_a_length_the_loop_runs() {
        assert_eq!(check_chunk(&[[0.0; 14]; 50]), Ok(50));
        assert!(check_chunk(&[]).is_err());
        assert!(check_chunk(&[[0.0; 14]; 65]).is_err());
        let mut bad = [[0.0; 14]; 3];
        bad[1][4] = f32::NAN;
        assert!(check_chunk(&bad).unwrap_err().contains("non-finite"));
    }

    #[test]
    fn a_trainer_that_fails_or_leaves_a_checkpoint_that_does_not_load_fails_the_job() {
        let dir = tempfile::tempdir().unwrap();
        let ckpt = dir.path().join("policy");
        let record = record_path(&ckpt);
        let sh = |script: &str| vec!["sh".to_string(), "-c".to_string(), script.to_string()];
        assert_eq!(train_then_probe(&sh("exit 3"), &ckpt, &record, None, "p").unwrap(), 3);
        let writes = sh(&format!("mkdir -p {0} && echo junk > {0}/model.safetensors", ckpt.display()));
        assert_eq!(train_then_probe(&writes, &ckpt, &record, None, "p").unwrap(), 1);
        assert!(!record.exists());
        // A server that exits at once never answers.
        let server = vec!["false".to_string(), "{port}".to_string()];
        assert!(probe(&ckpt, Some(&server), "p").unwrap_err().contains("exited before it served"));
    }
}
