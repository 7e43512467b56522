//! Operator input beside the leader arms: a keyboard, or a USB foot pedal (pedals
//! present themselves as a keyboard sending one key), read on its own thread and
//! turned into [`OperatorCommand`]s, the same commands LCM `operator_event_t` messages
//! give. Never on the real-time thread: the session's worker applies them through the
//! loop's bounded input queue.
//!
//! Keys (configurable in `[operator.keys]`): `t` takeover, `r` release, space (the
//! pedal) toggles takeover, `s` success, `f` failure, `x` re-record, `n` next trial
//! (evaluation), `e` e-stop. On a terminal the reader switches it to raw input
//! (no echo, no line buffering) and [`TerminalGuard`] restores it.

use std::io::Read;
use std::sync::mpsc::{Receiver, Sender, channel};

use serde::{Deserialize, Serialize};

/// The oldest leader-arm frames the follower still follows during a takeover, ns (a
/// leader whose frames are older is not followed).
pub const LEADER_MAX_AGE_NS: u64 = 50_000_000;

/// An episode mark (LeRobot's HIL flow).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeMark {
    /// The task was done: commit with success.
    Success,
    /// It was not: commit with failure.
    Failure,
    /// Drop the episode; do it again.
    ReRecord,
}

/// What the operator asks for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum OperatorCommand {
    /// Take over from the policy.
    Takeover,
    /// Hand back to the policy.
    Release,
    /// Take over if the policy has the arms, hand back if the operator has (the pedal).
    Toggle,
    /// Mark the episode (or, in evaluation, the trial).
    Mark(EpisodeMark, String),
    /// Start the next trial (evaluation) or restart the policy.
    Next,
    /// Emergency stop.
    EStop,
    /// Re-arm the policy after a controlled stop (watchdog, fault, e-stop).
    Rearm,
}

impl OperatorCommand {
    /// The command of an LCM `operator_event_t` (kinds 0-7; see `lcm/operator_event_t.lcm`).
    pub fn from_lcm(kind: i8, detail: &str) -> Option<OperatorCommand> {
        Some(match kind {
            0 => OperatorCommand::Takeover,
            1 => OperatorCommand::Release,
            2 => OperatorCommand::Mark(EpisodeMark::Success, detail.into()),
            3 => OperatorCommand::Mark(EpisodeMark::Failure, detail.into()),
            4 => OperatorCommand::Mark(EpisodeMark::ReRecord, detail.into()),
            5 => OperatorCommand::EStop,
            6 => OperatorCommand::Next,
            7 => OperatorCommand::Rearm,
            _ => return None,
        })
    }
}

/// Keys for each command (one character each).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeyMap {
    /// Take over.
    pub takeover: char,
    /// Hand back.
    pub release: char,
    /// Toggle (what a foot pedal sends; set it to the pedal's key).
    pub toggle: char,
    /// Success mark.
    pub success: char,
    /// Failure mark.
    pub failure: char,
    /// Re-record mark.
    pub rerecord: char,
    /// Next trial.
    pub next: char,
    /// E-stop.
    pub estop: char,
    /// Re-arm the policy after a stop.
    pub rearm: char,
}

impl Default for KeyMap {
    fn default() -> Self {
        KeyMap {
            takeover: 't',
            release: 'r',
            toggle: ' ',
            success: 's',
            failure: 'f',
            rerecord: 'x',
            next: 'n',
            estop: 'e',
            rearm: 'a',
        }
    }
}

impl KeyMap {
    /// Checks that no key does two things.
    pub fn validate(&self) -> Result<(), String> {
        let keys = [
            self.takeover,
            self.release,
            self.toggle,
            self.success,
            self.failure,
            self.rerecord,
            self.next,
            self.estop,
            self.rearm,
        ];
        for (i, a) in keys.iter().enumerate() {
            if keys[i + 1..].contains(a) {
                return Err(format!("[operator.keys]: {a:?} is bound to two commands"));
            }
        }
        Ok(())
    }

    /// The command of one key press.
    pub fn command(&self, key: char) -> Option<OperatorCommand> {
        let k = key.to_ascii_lowercase();
        Some(match k {
            _ if k == self.takeover => OperatorCommand::Takeover,
            _ if k == self.release => OperatorCommand::Release,
            _ if k == self.toggle => OperatorCommand::Toggle,
            _ if k == self.success => OperatorCommand::Mark(EpisodeMark::Success, "keyboard".into()),
            _ if k == self.failure => OperatorCommand::Mark(EpisodeMark::Failure, "keyboard".into()),
            _ if k == self.rerecord => OperatorCommand::Mark(EpisodeMark::ReRecord, "keyboard".into()),
            _ if k == self.next => OperatorCommand::Next,
            _ if k == self.estop => OperatorCommand::EStop,
            _ if k == self.rearm => OperatorCommand::Rearm,
            _ => return None,
        })
    }

    /// One line for the operator: which key does what.
    pub fn help(&self) -> String {
        let name = |c: char| if c == ' ' { "space".to_string() } else { c.to_string() };
        format!(
            "keys: {} takeover, {} release, {} toggle (pedal), {} success, {} failure, {} re-record, {} next trial, {} e-stop",
            name(self.takeover),
            name(self.release),
            name(self.toggle),
            name(self.success),
            name(self.failure),
            name(self.rerecord),
            name(self.next),
            name(self.estop)
        )
    }
}

/// Reads key presses from `input` until it ends or the receiver is gone, sending their
/// commands. Bytes that are not keys of the map are ignored.
pub fn read_keys(mut input: impl Read, map: &KeyMap, out: &Sender<OperatorCommand>) {
    let mut buf = [0u8; 64];
    loop {
        match input.read(&mut buf) {
            Ok(0) => return,
            Ok(n) => {
                for b in &buf[..n] {
                    if let Some(c) = map.command(char::from(*b))
                        && out.send(c).is_err()
                    {
                        return;
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => return,
        }
    }
}

/// Restores the terminal's settings when dropped.
pub struct TerminalGuard {
    saved: Option<libc::termios>,
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        if let Some(t) = self.saved.as_ref() {
            // SAFETY: fd 0 and a termios read from it by tcgetattr.
            unsafe { libc::tcsetattr(0, libc::TCSANOW, t) };
        }
    }
}

/// Starts the keyboard reader on standard input. On a terminal it switches to raw
/// input first (restored when the guard drops); otherwise (a pipe, a pedal's FIFO) it
/// reads bytes as they come.
pub fn spawn_keyboard(map: KeyMap) -> (Receiver<OperatorCommand>, TerminalGuard) {
    let (tx, rx) = channel();
    // SAFETY: isatty / tcgetattr / tcsetattr on fd 0 with a zeroed, then filled, termios.
    let saved = unsafe {
        if libc::isatty(0) == 1 {
            let mut t: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(0, &mut t) == 0 {
                let mut raw = t;
                raw.c_lflag &= !(libc::ICANON | libc::ECHO);
                raw.c_cc[libc::VMIN] = 1;
                raw.c_cc[libc::VTIME] = 0;
                libc::tcsetattr(0, libc::TCSANOW, &raw);
                Some(t)
            } else {
                None
            }
        } else {
            None
        }
    };
    std::thread::Builder::new()
        .name("operator-keys".into())
        .spawn(move || read_keys(std::io::stdin().lock(), &map, &tx))
        .map(|_| ())
        .unwrap_or_else(|e| eprintln!("warning: no keyboard input: {e}"));
    (rx, TerminalGuard { saved })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_map_to_commands_and_unknown_bytes_are_ignored() {
        let (tx, rx) = channel();
        read_keys(&b"tq R s\x1bxne"[..], &KeyMap::default(), &tx);
        drop(tx);
        let got: Vec<_> = rx.iter().collect();
        assert_eq!(
            got,
            vec![
                OperatorCommand::Takeover,
                OperatorCommand::Toggle,
                OperatorCommand::Release,
                OperatorCommand::Toggle,
                OperatorCommand::Mark(EpisodeMark::Success, "keyboard".into()),
                OperatorCommand::Mark(EpisodeMark::ReRecord, "keyboard".into()),
                OperatorCommand::Next,
                OperatorCommand::EStop,
            ]
        );
    }

    #[test]
    fn a_key_bound_twice_is_named() {
        let map = KeyMap { release: 't', ..KeyMap::default() };
        assert!(map.validate().unwrap_err().contains("'t'"));
        assert!(KeyMap::default().validate().is_ok());
    }

    #[test]
    fn lcm_event_kinds_match_the_type_file() {
        assert_eq!(OperatorCommand::from_lcm(0, ""), Some(OperatorCommand::Takeover));
        assert_eq!(OperatorCommand::from_lcm(6, ""), Some(OperatorCommand::Next));
        assert_eq!(
            OperatorCommand::from_lcm(3, "dropped it"),
            Some(OperatorCommand::Mark(EpisodeMark::Failure, "dropped it".into()))
        );
        assert_eq!(OperatorCommand::from_lcm(9, ""), None);
    }
}

/// The trials of an evaluation run on the robot (`[loop] mode = "evaluation"`):
/// takeover and recovery are off (the loop refuses them), each trial runs the policy
/// from the operator's "next" until their success or failure mark, and the results
/// go out in the evaluation report format shared with `embodirsi eval`.
#[derive(Clone, Debug)]
pub struct EvaluationLog {
    /// Scene name for the report (`robot` unless configured).
    pub scene: String,
    /// Task id or text.
    pub task: String,
    /// What is evaluated (the policy spec).
    pub policy: String,
    /// Scored trials.
    pub trials: Vec<record::evaluation::Trial>,
    running_since_ns: Option<u64>,
    voided: u32,
}

impl EvaluationLog {
    /// A log whose first trial starts with the run.
    pub fn new(scene: &str, task: &str, policy: &str) -> EvaluationLog {
        EvaluationLog {
            scene: scene.into(),
            task: task.into(),
            policy: policy.into(),
            trials: Vec::new(),
            running_since_ns: Some(0),
            voided: 0,
        }
    }

    /// The same log with no trial running: the first starts at the operator's "next".
    pub fn awaiting_next(mut self) -> EvaluationLog {
        self.running_since_ns = None;
        self
    }

    /// True while a trial runs.
    pub fn running(&self) -> bool {
        self.running_since_ns.is_some()
    }

    /// Starts the next trial at loop time `now_ns`; false if one is running.
    pub fn start(&mut self, now_ns: u64) -> bool {
        if self.running() {
            return false;
        }
        self.running_since_ns = Some(now_ns);
        true
    }

    /// Ends the running trial with `mark` at `now_ns` (re-record voids it); false if none runs.
    pub fn mark(&mut self, mark: EpisodeMark, note: &str, now_ns: u64) -> bool {
        let Some(since) = self.running_since_ns.take() else { return false };
        let success = match mark {
            EpisodeMark::Success => true,
            EpisodeMark::Failure => false,
            EpisodeMark::ReRecord => {
                self.voided += 1;
                return true;
            }
        };
        self.trials.push(record::evaluation::Trial {
            scene: self.scene.clone(),
            task: self.task.clone(),
            trial: self.trials.len() as u32,
            success,
            duration_s: now_ns.saturating_sub(since) as f64 * 1e-9,
            seed: None,
            note: note.into(),
            source_in_target_m: None,
            reset: Default::default(),
            reached: None,
        });
        true
    }

    /// Voids the running trial (a fault stopped the arms during it); false if none runs.
    pub fn abort(&mut self) -> bool {
        if self.running_since_ns.take().is_none() {
            return false;
        }
        self.voided += 1;
        true
    }

    /// Trials voided by re-record (or a fault).
    pub fn voided(&self) -> u32 {
        self.voided
    }

    /// The report (a trial still running at the end is not scored).
    pub fn report(&self) -> record::evaluation::EvaluationReport {
        record::evaluation::summarize(&self.policy, "robot", self.trials.clone())
    }
}

#[cfg(test)]
mod evaluation_tests {
    use super::*;

    #[test]
    fn trials_are_scored_by_marks_and_re_record_voids_one() {
        let mut log = EvaluationLog::new("robot", "S1-2", "shm:p");
        assert!(log.mark(EpisodeMark::Success, "ok", 2_000_000_000));
        assert!(!log.mark(EpisodeMark::Success, "twice", 2_100_000_000), "no trial runs after a mark");
        assert!(log.start(3_000_000_000));
        assert!(log.mark(EpisodeMark::ReRecord, "bumped the table", 4_000_000_000));
        assert!(log.start(5_000_000_000));
        assert!(log.mark(EpisodeMark::Failure, "missed", 9_000_000_000));
        let r = log.report();
        assert_eq!(r.tasks[0].trials, 2);
        assert_eq!(r.tasks[0].successes, 1);
        assert_eq!(log.voided(), 1);
        assert!((r.trials[1].duration_s - 4.0).abs() < 1e-9);
    }
}
