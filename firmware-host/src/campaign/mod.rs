//! Campaigns on the robot: a scene's subtasks x trials (an evaluation) or episodes to a
//! quota per task (a HIL collection) as one resumable plan, run by `firmware-host
//! campaign --plan FILE --out DIR` in one robot process.
//!
//! Before each trial the campaign announces it: the task, its instruction and where each
//! object goes (the reset `embodirsi eval --seed` draws for that trial), on stderr for
//! the person at the robot and as `campaign_trial_t` on LCM (the emulator's session
//! plays that person from it). At the operator's "next" the trial starts with the
//! policy's prompt set to the task's instruction, so the two cannot disagree; the
//! success or failure mark ends it. A re-record mark, a fault stop or the process ending
//! voids the attempt, and the same trial, on the same reset, is done again. The state
//! ([`state`]) and the report are written after every start and end.
//!
//! - [`plan`]: the campaign file and the order of its trials.
//! - [`state`]: `campaign.json`, each trial's attempts, and the report.

pub mod plan;
pub mod state;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::lcm::station::LcmStation;
use crate::lcm::types::CampaignTrialMsg;
use crate::operator::EpisodeMark;
use plan::{Kind, LoadedPlan};
use state::{CampaignState, Ended};

/// How often the next trial is announced again on LCM, ns (a listener that joins late,
/// or a lost datagram, hears it within this).
const ANNOUNCE_EVERY_NS: u64 = 500_000_000;

/// A campaign running in the robot process's session worker. See the module docs.
pub struct Campaign {
    plan: LoadedPlan,
    state: CampaignState,
    out: PathBuf,
    session: u32,
    /// The announced slot (the first one without a score), `None` once complete.
    current: Option<usize>,
    /// When the running attempt started (loop time, ns).
    running_since_ns: Option<u64>,
    next_announce_ns: u64,
    /// Where each object of the current slot's reset goes ([`Self::placement_of`]), drawn
    /// once per announcement: the status and LCM repeat it twice a second.
    placement: String,
    /// Set once every slot is scored: the run ends.
    stop: Arc<AtomicBool>,
    /// The first error writing the state (the run goes on; the state on disk is the last
    /// one written).
    pub write_error: Option<String>,
}

impl Campaign {
    /// The campaign of `plan` with `state` (new or resumed), writing into `out`; this run
    /// is session `state.sessions.len() - 1`. Sets `stop` once it is complete.
    pub fn new(plan: LoadedPlan, state: CampaignState, out: PathBuf, stop: Arc<AtomicBool>) -> Campaign {
        let session = state.sessions.len().saturating_sub(1) as u32;
        let current = state.next_pending();
        let mut c = Campaign {
            plan,
            state,
            out,
            session,
            current,
            running_since_ns: None,
            next_announce_ns: 0,
            placement: String::new(),
            stop,
            write_error: None,
        };
        c.write(true);
        c.announce();
        c
    }

    /// Evaluation or collection.
    pub fn kind(&self) -> Kind {
        self.plan.plan.kind
    }

    /// The state as it stands.
    pub fn state(&self) -> &CampaignState {
        &self.state
    }

    /// True once every slot is scored.
    pub fn complete(&self) -> bool {
        self.current.is_none()
    }

    /// The announced (or running) trial's slot, `None` once complete.
    pub fn current_slot(&self) -> Option<&state::SlotState> {
        self.current.map(|i| &self.state.slots[i])
    }

    /// True while a trial runs.
    pub fn running(&self) -> bool {
        self.running_since_ns.is_some()
    }

    /// Writes the state, and with `report` the report and its plot too (on the worker:
    /// a trial's start writes only the state, so that the policy's first observation does
    /// not wait for a plot).
    fn write(&mut self, report: bool) {
        let written = match report {
            true => self.state.write(&self.out, &self.plan.scene),
            false => self.state.write_state(&self.out),
        };
        if let Err(e) = written {
            eprintln!("campaign: {e:#}");
            self.write_error.get_or_insert(format!("{e:#}"));
        }
    }

    /// Where each object of slot `i`'s reset goes, for a person: world frame, m and deg.
    fn placement_of(&self, i: usize) -> String {
        let scene = &self.plan.scene;
        let seed = self.state.slots[i].seed;
        let Ok(sample) = sim_twin::reset_sampler::sample(scene, seed, &Default::default()) else {
            return String::from("(the scene's reset sampler failed)");
        };
        let poses = sample.object_poses(scene);
        scene
            .spec
            .objects
            .iter()
            .zip(poses)
            .map(|(o, p)| {
                let yaw = p.rotation.euler_angles().2.to_degrees();
                format!("{} at x {:+.3} m, y {:+.3} m, yaw {yaw:+.0} deg", o.name, p.translation.x, p.translation.y)
            })
            .collect::<Vec<_>>()
            .join("; ")
    }

    /// What to set up for the announced trial (task, instruction, where each object
    /// goes), empty once complete or while a trial runs.
    pub fn setup(&self) -> String {
        match self.current.filter(|_| !self.running()) {
            Some(i) => {
                let s = &self.state.slots[i];
                format!("{} #{} \"{}\": {}", s.task, s.task_trial, self.plan.instruction(&s.task), self.placement)
            }
            None => String::new(),
        }
    }

    /// Says on stderr which trial is next and how to set it up.
    fn announce(&mut self) {
        let Some(i) = self.current else {
            eprintln!(
                "campaign: complete: {} of {} trials scored; report in {}",
                self.state.scored(),
                self.state.slots.len(),
                self.out.join("report.md").display()
            );
            self.placement.clear();
            self.stop.store(true, Ordering::Relaxed);
            return;
        };
        self.placement = self.placement_of(i);
        let s = &self.state.slots[i];
        let attempt = s.attempts.len() + 1;
        let again = if attempt > 1 { format!(" (attempt {attempt})") } else { String::new() };
        eprintln!(
            "campaign: trial {} of {}{again}: {} #{} \"{}\"\ncampaign: reset: {}\ncampaign: set the scene up, then next",
            i + 1,
            self.state.slots.len(),
            s.task,
            s.task_trial,
            self.plan.instruction(&s.task),
            self.placement,
        );
        self.next_announce_ns = 0;
    }

    /// The announcement of the current slot as published on LCM.
    fn message(&self, now_ns: u64, session: i64) -> CampaignTrialMsg {
        let mut m = CampaignTrialMsg {
            utime: (now_ns / 1000) as i64,
            session,
            campaign: self.state.fingerprint.clone(),
            trials: self.state.slots.len() as i32,
            scene: self.state.scene.clone(),
            done: self.current.is_none(),
            running: self.running(),
            ..CampaignTrialMsg::default()
        };
        if let Some(i) = self.current {
            let s = &self.state.slots[i];
            m.trial = i as i32;
            m.attempt = (s.attempts.len() + usize::from(!self.running())) as i32;
            m.task = s.task.clone();
            m.instruction = self.plan.instruction(&s.task).into();
            m.task_trial = s.task_trial as i32;
            m.reset_seed = s.seed as i64;
            m.placement = self.placement.clone();
        }
        m
    }

    /// After every tick record (loop time `now_ns`): the announcement again on LCM when due.
    pub fn on_record(&mut self, now_ns: u64, lcm: Option<&mut LcmStation>) {
        let Some(lcm) = lcm else { return };
        if now_ns < self.next_announce_ns {
            return;
        }
        self.next_announce_ns = now_ns + ANNOUNCE_EVERY_NS;
        let m = self.message(now_ns, lcm.session());
        lcm.publish_campaign(&m);
    }

    /// The operator's "next" at loop time `now_ns`: the announced trial starts. Returns
    /// its task id and instruction, or `None` when the campaign is complete or a trial
    /// already runs.
    pub fn begin(&mut self, now_ns: u64) -> Option<(String, String)> {
        let i = self.current?;
        if self.running() {
            return None;
        }
        self.state.begin(i, self.session);
        self.running_since_ns = Some(now_ns);
        self.next_announce_ns = 0;
        self.write(false);
        let task = self.state.slots[i].task.clone();
        let instruction = self.plan.instruction(&task).to_string();
        eprintln!("campaign: trial {} of {} started: {task}", i + 1, self.state.slots.len());
        Some((task, instruction))
    }

    /// The running trial ends with the operator's `mark` at `now_ns`; false if none runs.
    pub fn mark(&mut self, mark: EpisodeMark, note: &str, now_ns: u64) -> bool {
        let ended = match mark {
            EpisodeMark::Success => Ended::Success,
            EpisodeMark::Failure => Ended::Failure,
            EpisodeMark::ReRecord => Ended::ReRecord,
        };
        self.end(ended, note, now_ns)
    }

    /// A fault stopped the arms during the running trial (`why`): it is void.
    pub fn interrupt(&mut self, why: &str, now_ns: u64) -> bool {
        self.end(Ended::Fault, why, now_ns)
    }

    fn end(&mut self, ended: Ended, note: &str, now_ns: u64) -> bool {
        let (Some(i), Some(since)) = (self.current, self.running_since_ns.take()) else { return false };
        let duration_s = now_ns.saturating_sub(since) as f64 * 1e-9;
        let filled = self.state.end(i, ended, note, duration_s);
        let word = match (ended, filled) {
            (_, true) => "scored",
            (Ended::Failure, false) => "kept in the dataset, not counted: it is done again",
            _ => "void: it is done again",
        };
        eprintln!("campaign: trial {} {ended:?} {note:?}: {word}", i + 1);
        self.current = self.state.next_pending();
        self.write(true);
        self.announce();
        true
    }
}
