//! Whole evaluation sessions in the emulator: it plays the world and the person at the
//! robot. Once the robot process holds the arms at rest at the start pose (its
//! `[evaluation] start_pose`, the twin's home), it resets the scene's objects from the
//! scene's seeded reset sampler (trial k of task T from `eval_seed(seed, T, k)`: the
//! resets of `embodirsi eval --seed`), lets them settle and the cameras show them, and
//! says "next"; it judges the trial with the twin's success predicate every 0.2 s from
//! the start, as `eval` does, and marks it success, or failure at `max_seconds`. It talks
//! as an operator does: LCM `operator_event_t` messages signed with the operator key,
//! for the session that the robot process publishes in `robot_state_t`. It writes the
//! `record::evaluation` report that `eval` writes, with each trial's seed, reset and the
//! predicate's last reason.
//!
//! With `follow_campaign`, the trials are a campaign's (`firmware-host campaign`): each
//! one's task and reset seed come from the robot process's `campaign_trial_t`
//! announcement, as a person at the robot reads them, and each attempt it announces is
//! set up, started and judged once (a redone trial is a new attempt).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, TryRecvError};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use control::JointVector;
use record::evaluation::{EvaluationReport, Trial};
use serde::{Deserialize, Serialize};
use sim_twin::Twin;
use sim_twin::scene::TaskSpec;

use crate::lcm::auth::OperatorKey;
use crate::lcm::station::LcmConfig;
use crate::lcm::types::{CampaignTrialMsg, OperatorEventMsg, RobotStateMsg, Signature};
use crate::lcm::udpm::{LcmPublisher, LcmSubscriber, UdpmUrl};

/// `[session]` of the emulator config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SessionSettings {
    /// The subtask of the twin's scene the trials are of (e.g. `S1-1`); the robot
    /// process's `[policy] prompt` should be its instruction.
    pub task: String,
    /// Trials to run.
    pub trials: u32,
    /// Evaluation seed: trial k resets with `eval_seed(seed, task, k)` (`eval --seed`).
    pub seed: u64,
    /// A trial the predicate has not passed by then is a failure, s (`eval --max-seconds`).
    pub max_seconds: f64,
    /// Folder for `report.json` and `report.md`.
    pub report: Option<PathBuf>,
    /// What is evaluated, for the report (the policy the robot process runs).
    pub policy: String,
    /// The sender name of the emulator's operator messages.
    pub sender: String,
    /// Play the person at the robot for a campaign: each trial's task and reset from
    /// the robot process's announcements (`task`, `trials` and `seed` are not used).
    pub follow_campaign: bool,
}

impl Default for SessionSettings {
    fn default() -> Self {
        SessionSettings {
            task: String::new(),
            trials: 1,
            seed: 0,
            max_seconds: 20.0,
            report: None,
            policy: "robot process".into(),
            sender: "emulator".into(),
            follow_campaign: false,
        }
    }
}

/// The robot process at rest at the start pose for this long says "ready", ns.
const READY_FOR_NS: u64 = 300_000_000;
/// Joint error to the start pose that counts as there, rad: the robot's own tolerance
/// plus the feedback's noise.
const AT_START_RAD: f64 = crate::session::trials::AT_START_RAD + 0.01;
/// Joint speed that counts as at rest, rad/s: the robot's own, with slack for the
/// state messages' decimation.
const REST_SPEED: f64 = 2.0 * crate::session::REST_SPEED;
/// The predicate's period, ns (`eval` checks every 10th 50 Hz step).
const CHECK_EVERY_NS: u64 = 200_000_000;
/// From the reset to "next", ns: the objects settle (as a fresh twin's do for
/// `sim_twin::twin::SETTLE_S`) and the cameras' frames of the reset scene reach the robot
/// process (a 30 Hz frame, its encoding and transport: under 0.1 s). Sent at once, the
/// first observation showed the scene of the trial before.
const RESET_TO_NEXT_NS: u64 = 500_000_000;
/// A "next" not answered by the policy taking the arms is sent again after this, ns.
const RESEND_NEXT_NS: u64 = 1_000_000_000;
/// A robot state older than this means the robot process is not there.
const STATE_FRESH: Duration = Duration::from_millis(500);
/// Tries of "next" before the session gives up.
const NEXT_TRIES: u32 = 5;

/// `operator_event_t.kind` values.
const KIND_SUCCESS: i8 = 2;
const KIND_FAILURE: i8 = 3;
const KIND_NEXT: i8 = 6;
/// `robot_state_t.source` values.
const SOURCE_HOLD: i8 = 0;
const SOURCE_POLICY: i8 = 1;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Waiting for the arms at rest at the start pose, holding (since when).
    WaitReady(Option<u64>),
    /// The scene was reset then; "next" follows once it has settled and been seen.
    Settling(u64),
    /// "next" sent (when, and how often).
    Starting(u64, u32),
    /// The trial runs since then; the next check is due then.
    Running { since_ns: u64, next_check_ns: u64 },
    /// Every trial is scored (or the session gave up).
    Done,
}

/// What the session's listener heard.
enum Heard {
    State(Box<RobotStateMsg>),
    Campaign(Box<CampaignTrialMsg>),
}

/// One emulated evaluation session. See the module docs.
pub struct EmulatedSession {
    settings: SessionSettings,
    task: TaskSpec,
    scene: String,
    start_pose: JointVector,
    key: OperatorKey,
    publisher: LcmPublisher,
    event_channel: String,
    states: Receiver<Heard>,
    stop: Arc<AtomicBool>,
    listener: Option<JoinHandle<()>>,
    latest: Option<RobotStateMsg>,
    /// When the latest state arrived: a robot process that is gone is not ready.
    latest_heard: Option<std::time::Instant>,
    phase: Phase,
    sequence: i64,
    trials: Vec<Trial>,
    /// The latest campaign announcement (`follow_campaign`).
    announced: Option<CampaignTrialMsg>,
    /// The campaign attempt set up last: session, slot, attempt.
    attempt: Option<(i64, i32, i32)>,
    /// The trial's number within its task and its reset seed.
    running_trial: (u32, u64),
    /// Why the session ended before its last trial, if it did.
    pub aborted: Option<String>,
}

impl EmulatedSession {
    /// A session on `twin`'s scene, talking on `lcm` (its `key_file` signs the messages).
    pub fn start(settings: SessionSettings, lcm: &LcmConfig, twin: &Twin) -> Result<EmulatedSession> {
        let scene = twin.scene();
        let first = if settings.follow_campaign { scene.spec.tasks.first() } else { None };
        let Some(task) = first.or_else(|| scene.spec.tasks.iter().find(|t| t.id.eq_ignore_ascii_case(&settings.task)))
        else {
            let ids: Vec<_> = scene.spec.tasks.iter().map(|t| t.id.as_str()).collect();
            bail!("session.task = {:?}: scene {} has the tasks {}", settings.task, scene.spec.name, ids.join(", "));
        };
        if settings.trials == 0 || !(settings.max_seconds.is_finite() && settings.max_seconds > 0.0) {
            bail!("session.trials must be at least 1 and session.max_seconds a time > 0 s");
        }
        let key_file = lcm.key_file.as_ref().ok_or_else(|| anyhow!("[session] needs [lcm] key_file: it signs"))?;
        let key = OperatorKey::load(key_file).map_err(|e| anyhow!("lcm.key_file: {e}"))?;
        let url = UdpmUrl::parse(&lcm.url).map_err(|e| anyhow!("lcm.url: {e}"))?;
        let publisher = LcmPublisher::new(&url, lcm.interface).with_context(|| format!("LCM on {}", lcm.url))?;
        let mut subscriber = LcmSubscriber::new(&url, lcm.interface).with_context(|| format!("LCM on {}", lcm.url))?;
        let (tx, states) = std::sync::mpsc::sync_channel(64);
        let stop = Arc::new(AtomicBool::new(false));
        let (flag, channel, campaign) = (stop.clone(), lcm.state_channel.clone(), lcm.campaign_channel.clone());
        let listener = std::thread::Builder::new()
            .name("session-lcm".into())
            .spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    let Ok(Some((ch, data))) = subscriber.recv(Duration::from_millis(100)) else { continue };
                    let heard = if ch == channel {
                        RobotStateMsg::decode(&data).ok().map(|m| Heard::State(Box::new(m)))
                    } else if ch == campaign {
                        CampaignTrialMsg::decode(&data).ok().map(|m| Heard::Campaign(Box::new(m)))
                    } else {
                        None
                    };
                    // A full queue means the emulator is behind: the newest message wins later.
                    if let Some(h) = heard {
                        let _ = tx.try_send(h);
                    }
                }
            })
            .context("starting the session's LCM listener")?;
        Ok(EmulatedSession {
            task: task.clone(),
            scene: scene.spec.name.clone(),
            start_pose: twin.station().home,
            settings,
            key,
            publisher,
            event_channel: lcm.event_channel.clone(),
            states,
            stop,
            listener: Some(listener),
            latest: None,
            latest_heard: None,
            phase: Phase::WaitReady(None),
            sequence: 0,
            trials: Vec::new(),
            announced: None,
            attempt: None,
            running_trial: (0, 0),
            aborted: None,
        })
    }

    /// True once every trial is scored (or the session gave up).
    pub fn done(&self) -> bool {
        self.phase == Phase::Done
    }

    /// Trials scored so far.
    pub fn trials(&self) -> &[Trial] {
        &self.trials
    }

    /// The report of the trials scored so far, in `embodirsi eval`'s format.
    pub fn report(&self) -> EvaluationReport {
        let setting = "autonomous (policy only), emulated: the robot process over the emulated CAN bus and cameras";
        record::evaluation::summarize(&self.settings.policy, setting, self.trials.clone())
    }

    /// Writes `report.json` and `report.md` into the configured folder (if any).
    pub fn write_report(&self) -> Result<Option<PathBuf>> {
        let Some(dir) = &self.settings.report else { return Ok(None) };
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let report = self.report();
        let path = dir.join("report.json");
        record::durable::write_atomic(&path, serde_json::to_string_pretty(&report)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        let md = dir.join("report.md");
        record::durable::write_atomic(&md, record::evaluation::markdown(&report).as_bytes())
            .with_context(|| format!("writing {}", md.display()))?;
        Ok(Some(path))
    }

    fn send(&mut self, kind: i8, detail: &str) {
        let Some(session) = self.latest.as_ref().map(|s| s.session) else { return };
        self.sequence += 1;
        let mut m = OperatorEventMsg {
            utime: (cameras::monotonic_ns() / 1000) as i64,
            kind,
            detail: detail.into(),
            signature: Signature {
                session,
                sequence: self.sequence,
                sender: self.settings.sender.clone(),
                mac: [0; 32],
            },
        };
        m.signature.mac = self.key.sign(&self.event_channel, &m.encode_unsigned());
        if let Err(e) = self.publisher.publish(&self.event_channel, &m.encode()) {
            eprintln!("session: sending an operator event: {e}");
        }
    }

    fn ready(&self) -> bool {
        let fresh = self.latest_heard.is_some_and(|t| t.elapsed() < STATE_FRESH);
        fresh
            && self.latest.as_ref().is_some_and(|s| {
                s.source == SOURCE_HOLD
                    && s.velocity.iter().all(|v| v.abs() < REST_SPEED)
                    && self.start_pose.max_abs_diff(&JointVector(s.position)) <= AT_START_RAD
            })
    }

    /// After every emulator step (time `now_ns`): reads the robot's state, and resets,
    /// starts, judges and marks trials.
    pub fn on_step(&mut self, twin: &mut Twin, now_ns: u64) {
        loop {
            match self.states.try_recv() {
                Ok(Heard::State(m)) => {
                    self.latest = Some(*m);
                    self.latest_heard = Some(std::time::Instant::now());
                }
                Ok(Heard::Campaign(m)) => self.announced = Some(*m),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    self.abort("the session's LCM listener stopped".into());
                    return;
                }
            }
        }
        let k = self.trials.len() as u32;
        match self.phase {
            Phase::Done => {}
            Phase::WaitReady(since) => match (self.ready(), since) {
                (false, _) => self.phase = Phase::WaitReady(None),
                (true, None) => self.phase = Phase::WaitReady(Some(now_ns)),
                (true, Some(t)) if now_ns - t >= READY_FOR_NS => {
                    let next = if self.settings.follow_campaign {
                        match self.campaign_trial(twin) {
                            Some(next) => next,
                            None => return,
                        }
                    } else {
                        (k, sim_twin::reset_sampler::eval_seed(self.settings.seed, &self.task.id, u64::from(k)))
                    };
                    let (task_trial, seed) = next;
                    if let Err(e) = twin.reset_objects(seed) {
                        self.abort(format!("resetting the scene for trial {k}: {e}"));
                        return;
                    }
                    self.running_trial = (task_trial, seed);
                    eprintln!("session: trial {}: scene reset (seed {seed})", k + 1);
                    self.phase = Phase::Settling(now_ns);
                }
                (true, Some(_)) => {}
            },
            Phase::Settling(reset_ns) => {
                if now_ns - reset_ns >= RESET_TO_NEXT_NS {
                    self.send(KIND_NEXT, "");
                    self.phase = Phase::Starting(now_ns, 1);
                }
            }
            Phase::Starting(sent_ns, tries) => {
                if self.latest.as_ref().is_some_and(|s| s.source == SOURCE_POLICY) {
                    self.phase = Phase::Running { since_ns: now_ns, next_check_ns: now_ns + CHECK_EVERY_NS };
                } else if now_ns - sent_ns >= RESEND_NEXT_NS {
                    if tries >= NEXT_TRIES && self.settings.follow_campaign {
                        // The robot process may have gone (a campaign is resumed by a new
                        // one): wait for it, and for its announcement, again.
                        eprintln!("session: the robot process did not start the trial; waiting for it again");
                        self.phase = Phase::WaitReady(None);
                        return;
                    }
                    if tries >= NEXT_TRIES {
                        self.abort(format!(
                            "the robot process did not start trial {k} after {tries} \"next\" messages \
                             (are its [lcm] key_file and interface the emulator's?)"
                        ));
                        return;
                    }
                    self.send(KIND_NEXT, "");
                    self.phase = Phase::Starting(now_ns, tries + 1);
                }
            }
            Phase::Running { since_ns, next_check_ns } => {
                if now_ns < next_check_ns {
                    return;
                }
                let verdict = sim_twin::success::check(twin, &self.task);
                let elapsed_s = (now_ns - since_ns) as f64 * 1e-9;
                let out_of_time = elapsed_s + 1e-9 >= self.settings.max_seconds;
                if !(verdict.success || out_of_time) {
                    self.phase = Phase::Running { since_ns, next_check_ns: next_check_ns + CHECK_EVERY_NS };
                    return;
                }
                let (task_trial, seed) = self.running_trial;
                self.trials.push(Trial {
                    scene: self.scene.clone(),
                    task: self.task.id.clone(),
                    trial: task_trial,
                    success: verdict.success,
                    duration_s: if verdict.success { elapsed_s } else { self.settings.max_seconds },
                    seed: Some(seed),
                    note: verdict.reason.clone(),
                    source_in_target_m: Some(verdict.source_in_target),
                    reset: twin.reset_sample().offsets(),
                    reached: None,
                });
                let (kind, word) = if verdict.success { (KIND_SUCCESS, "success") } else { (KIND_FAILURE, "failure") };
                eprintln!("session: trial {} {word} after {elapsed_s:.1} s {}", k + 1, verdict.reason);
                self.send(kind, &verdict.reason);
                let all = !self.settings.follow_campaign && self.trials.len() as u32 >= self.settings.trials;
                self.phase = if all { Phase::Done } else { Phase::WaitReady(None) };
            }
        }
    }

    /// The announced campaign trial to set up next, once: its number within its task and
    /// its reset seed (the task becomes the announced one). `None` while none is due.
    fn campaign_trial(&mut self, twin: &Twin) -> Option<(u32, u64)> {
        let session = self.latest.as_ref()?.session;
        let m = self.announced.as_ref().filter(|m| m.session == session && !m.running)?;
        if m.done {
            eprintln!("session: the campaign is complete");
            self.phase = Phase::Done;
            return None;
        }
        let key = (m.session, m.trial, m.attempt);
        if self.attempt == Some(key) {
            return None;
        }
        if m.scene != self.scene {
            let why = format!("the campaign is of scene {:?}, the twin holds {:?}", m.scene, self.scene);
            self.abort(why);
            return None;
        }
        let Some(task) = twin.scene().spec.tasks.iter().find(|t| t.id == m.task) else {
            let why = format!("the campaign announced task {:?}, not one of scene {}", m.task, self.scene);
            self.abort(why);
            return None;
        };
        eprintln!("session: campaign trial {} of {} (attempt {}): {}", m.trial + 1, m.trials, m.attempt, m.task);
        let next = (u32::try_from(m.task_trial).unwrap_or(0), m.reset_seed as u64);
        self.task = task.clone();
        self.attempt = Some(key);
        Some(next)
    }

    fn abort(&mut self, why: String) {
        eprintln!("session: {why}");
        self.aborted = Some(why);
        self.phase = Phase::Done;
    }
}

impl Drop for EmulatedSession {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(l) = self.listener.take() {
            let _ = l.join();
        }
    }
}
