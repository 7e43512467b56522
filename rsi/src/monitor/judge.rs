//! A VLM judge out of process: any program that reads one JSON request per line on
//! stdin and answers one JSON line on stdout (`--judge "python my_vlm_judge.py"`).
//!
//! Requests (`kind` says which):
//! ```json
//! {"kind":"decide","task":"S3-1","instruction":"put the soda bottle on the shelf",
//!  "time_s":4.2,"image_times_s":[3.4,3.6,3.8,4.0,4.2],
//!  "images":{"cam_high":["/tmp/.../000017-cam_high.png", ...], "cam_left_wrist":[...], ...},
//!  "programmatic":{"decision":{"kind":"recover","confidence":0.8,...},"failure":"slip",...}}
//! {"kind":"attribute","task":"S3-1","instruction":"...","record":{...the episode record...}}
//! ```
//! Replies:
//! ```json
//! {"decision":"continue|recover|complete","confidence":0.0-1.0,"reason":"..."}
//! {"subject":"source|target|neither","confidence":0.0-1.0,"reason":"..."}
//! ```
//! The images are the monitor's window: every camera as the monitor saw it at each of
//! its last [`WINDOW_FRAMES`] looks (5 Hz, so the last second), oldest first, as PNG
//! files in a folder of the judge's own that holds only the window (it is removed with
//! the judge). The judge proposes only: the geometric success check and the
//! object-holding test stay programmatic, and the loop's gates still decide.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use anyhow::{Context, Result, bail};
use control::DecisionKind;
use serde::{Deserialize, Serialize};

use super::Diagnosis;

/// A judge's answer to a `decide` request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecideReply {
    /// continue / recover / complete.
    pub decision: DecisionKind,
    /// In [0, 1].
    pub confidence: f32,
    /// Why.
    #[serde(default)]
    pub reason: String,
}

/// A judge's answer to an `attribute` request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AttributeReply {
    /// `source`, `target` or `neither`.
    pub subject: crate::diagnosis::Subject,
    /// In [0, 1].
    pub confidence: f32,
    /// Why.
    #[serde(default)]
    pub reason: String,
}

/// Looks of the monitor a `decide` request shows the judge (5 Hz: the last second).
pub const WINDOW_FRAMES: usize = 5;

/// The monitor's last looks, as PNG files: their times (s) and per camera the files.
struct FrameWindow {
    dir: tempfile::TempDir,
    looks: std::collections::VecDeque<(f64, Vec<(String, std::path::PathBuf)>)>,
    written: u64,
}

impl FrameWindow {
    /// Adds a look at `time_s`; the oldest beyond the window is deleted.
    fn push(&mut self, time_s: f64, frames: &[(String, sim_twin::render::Frame)]) -> Result<()> {
        let mut files = Vec::with_capacity(frames.len());
        for (camera, frame) in frames {
            let path = self.dir.path().join(format!("{:06}-{camera}.png", self.written));
            frame.write_png(&path).with_context(|| format!("writing {} for the judge", path.display()))?;
            files.push((camera.clone(), path));
        }
        self.written += 1;
        self.looks.push_back((time_s, files));
        self.keep(WINDOW_FRAMES);
        Ok(())
    }

    /// Drops the oldest looks, and their files, beyond the newest `n`.
    fn keep(&mut self, n: usize) {
        while self.looks.len() > n {
            if let Some((_, old)) = self.looks.pop_front() {
                for (_, path) in old {
                    let _ = std::fs::remove_file(path);
                }
            }
        }
    }

    /// `images` (per camera, the files oldest first) and `image_times_s` of a request.
    fn fields(&self) -> (serde_json::Value, serde_json::Value) {
        let mut images = serde_json::Map::new();
        for (_, files) in &self.looks {
            for (camera, path) in files {
                let list = images.entry(camera.clone()).or_insert_with(|| serde_json::Value::Array(Vec::new()));
                if let serde_json::Value::Array(v) = list {
                    v.push(serde_json::Value::String(path.display().to_string()));
                }
            }
        }
        let times: Vec<f64> = self.looks.iter().map(|(t, _)| *t).collect();
        (serde_json::Value::Object(images), serde_json::json!(times))
    }
}

/// A running judge process.
pub struct ExternalJudge {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    command: String,
    window: FrameWindow,
}

impl ExternalJudge {
    /// Starts `command` with `sh -c`.
    pub fn spawn(command: &str) -> Result<ExternalJudge> {
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(command)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the judge `{command}`"))?;
        let stdin = child.stdin.take().context("the judge's stdin")?;
        let stdout = BufReader::new(child.stdout.take().context("the judge's stdout")?);
        let dir = tempfile::Builder::new().prefix("embodirsi-judge-").tempdir().context("the judge's image folder")?;
        let window = FrameWindow { dir, looks: Default::default(), written: 0 };
        Ok(ExternalJudge { child, stdin, stdout, command: command.into(), window })
    }

    /// What the monitor saw at `time_s` (s into the episode): each camera's frame, named.
    /// The next `decide` requests show it, with the rest of the window.
    pub fn see(&mut self, time_s: f64, frames: &[(String, sim_twin::render::Frame)]) -> Result<()> {
        self.window.push(time_s, frames)
    }

    /// Forgets the window (a new episode starts).
    pub fn clear_window(&mut self) {
        self.window.keep(0);
    }

    fn ask<T: for<'de> Deserialize<'de>>(&mut self, request: &serde_json::Value) -> Result<T> {
        let mut line = serde_json::to_string(request)?;
        line.push('\n');
        self.stdin
            .write_all(line.as_bytes())
            .and_then(|_| self.stdin.flush())
            .with_context(|| format!("writing to the judge `{}` (did it exit?)", self.command))?;
        let mut reply = String::new();
        let n = self.stdout.read_line(&mut reply).with_context(|| format!("reading the judge `{}`", self.command))?;
        if n == 0 {
            bail!("the judge `{}` closed its output without answering", self.command);
        }
        serde_json::from_str(reply.trim()).with_context(|| format!("the judge's reply {:?}", reply.trim()))
    }

    /// Asks for a decision; `request` is the `decide` request of the module docs.
    /// The reply replaces the proposal's kind, confidence and reason.
    pub fn decide(&mut self, request: &serde_json::Value, programmatic: &Diagnosis) -> Result<Diagnosis> {
        let mut request = request.clone();
        if let serde_json::Value::Object(fields) = &mut request {
            let (images, times) = self.window.fields();
            fields.insert("images".into(), images);
            fields.insert("image_times_s".into(), times);
        }
        let r: DecideReply = self.ask(&request)?;
        if !(0.0..=1.0).contains(&r.confidence) {
            bail!("the judge's confidence {} is outside [0, 1]", r.confidence);
        }
        let mut d = programmatic.clone();
        d.decision.kind = r.decision;
        d.decision.confidence = r.confidence;
        d.reason = format!("judge: {}", r.reason);
        Ok(d)
    }

    /// Asks for the attribution of a final failure.
    pub fn attribute(&mut self, request: &serde_json::Value) -> Result<AttributeReply> {
        let r: AttributeReply = self.ask(request)?;
        if !(0.0..=1.0).contains(&r.confidence) {
            bail!("the judge's confidence {} is outside [0, 1]", r.confidence);
        }
        Ok(r)
    }
}

impl Drop for ExternalJudge {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::monitor::{MonitorSettings, ProgrammaticMonitor, Snapshot};

    #[test]
    fn a_judge_process_replaces_the_proposal_but_not_the_geometry() {
        let script = r#"while read -r line; do
            case "$line" in
              *'"attribute"'*) echo '{"subject":"target","confidence":0.9,"reason":"missed the shelf"}' ;;
              *) echo '{"decision":"recover","confidence":0.85,"reason":"looks dropped"}' ;;
            esac
          done"#;
        let mut judge = ExternalJudge::spawn(script).unwrap();
        let mut m = ProgrammaticMonitor::new(MonitorSettings::default());
        let s = Snapshot {
            time_s: 0.0,
            command: control::JointVector([0.0; 14]),
            joints: control::JointVector([0.0; 14]),
            opening: 1.0,
            tcp: [0.0; 3],
            source: [1.0, 0.0, 0.0],
            source_speed: 0.0,
            source_tilt_deg: 0.0,
            held: false,
            other_moved: (0.0, false),
            success: false,
            reason: String::new(),
        };
        let p = m.observe(s, 7);
        let d = judge.decide(&serde_json::json!({"kind": "decide", "task": "S1-1"}), &p).unwrap();
        assert_eq!((d.decision.kind, d.decision.confidence), (DecisionKind::Recover, 0.85));
        assert_eq!((d.decision.geometric_success, d.decision.observed_ns), (false, 7));
        let a = judge.attribute(&serde_json::json!({"kind": "attribute"})).unwrap();
        assert_eq!(a.subject, crate::diagnosis::Subject::Target);
        // A judge that answers nonsense is an error, not a decision.
        let mut bad = ExternalJudge::spawn("read -r line; echo '{\"decision\":\"maybe\"}'").unwrap();
        assert!(bad.decide(&serde_json::json!({"kind": "decide"}), &p).is_err());
    }
}
