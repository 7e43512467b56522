//! A VLM judge out of process: any program that reads one JSON request per line on
//! stdin and answers one JSON line on stdout (`--judge "python my_vlm_judge.py"`).
//!
//! Requests (`kind` says which):
//! ```json
//! {"kind":"decide","task":"S3-1","instruction":"put the soda bottle on the shelf",
//!  "time_s":4.2,"images":{"cam_high":"/tmp/.../cam_high.png"},
//!  "programmatic":{"decision":{"kind":"recover","confidence":0.8,...},"failure":"slip",...}}
//! {"kind":"attribute","task":"S3-1","instruction":"...","record":{...the episode record...}}
//! ```
//! Replies:
//! ```json
//! {"decision":"continue|recover|complete","confidence":0.0-1.0,"reason":"..."}
//! {"subject":"source|target|neither","confidence":0.0-1.0,"reason":"..."}
//! ```
//! The judge proposes only: the geometric success check and the object-holding test
//! stay programmatic, and the loop's gates still decide.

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

/// A running judge process.
pub struct ExternalJudge {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    command: String,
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
        Ok(ExternalJudge { child, stdin, stdout, command: command.into() })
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
        let r: DecideReply = self.ask(request)?;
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
