//! The campaign's state (`campaign.json` in its folder), written after every trial's
//! start and end: each planned trial (slot) with its reset, every attempt at it and how
//! that attempt ended, and the scored trial once it has one. Rerunning the campaign reads
//! it and continues at the first slot without a score; an attempt the state still shows
//! running (the process was killed, the machine lost power) is recorded as interrupted
//! and its slot is done again, on the same reset.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use record::evaluation::{EvaluationReport, Trial};
use serde::{Deserialize, Serialize};

use super::plan::{Kind, LoadedPlan};

/// The state file's name in the campaign folder.
pub const STATE_FILE: &str = "campaign.json";
/// The largest state file read back, bytes (a 100,000-trial campaign is a few tens of MB).
pub const MAX_STATE_BYTES: u64 = 256 << 20;

/// How an attempt ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ended {
    /// Still running (in the file: the process ended during it).
    Running,
    /// The operator (or the emulator) marked success.
    Success,
    /// Marked failure.
    Failure,
    /// Marked re-record: void, done again.
    ReRecord,
    /// A fault stopped the arms during it: void, done again.
    Fault,
    /// The process ended during it: void, done again.
    Interrupted,
}

impl Ended {
    /// Whether an attempt that ended so fills its slot: an evaluation trial is scored by
    /// a success or failure mark; a collection slot by an episode marked success.
    pub fn fills(self, kind: Kind) -> bool {
        match kind {
            Kind::Evaluation => matches!(self, Ended::Success | Ended::Failure),
            Kind::Collection => self == Ended::Success,
        }
    }
}

/// One attempt at a slot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// The run (from 0: the first `firmware-host campaign`, then each resume) it was in.
    pub session: u32,
    /// How it ended.
    pub ended: Ended,
    /// The mark's note, the fault, or why it was interrupted.
    pub note: String,
    /// From "next" to its end, s (0 while running or when interrupted).
    pub duration_s: f64,
}

/// One planned trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlotState {
    /// Task id.
    pub task: String,
    /// Trial number within the task, from 0.
    pub task_trial: u32,
    /// Its reset's seed: `embodirsi eval --seed`'s trial `task_trial` of `task`.
    pub seed: u64,
    /// Its reset: per reset group, the offset from the nominal pose `[dx m, dy m, dyaw
    /// rad]`, world frame.
    pub reset: BTreeMap<String, [f64; 3]>,
    /// Every attempt, in order.
    pub attempts: Vec<Attempt>,
    /// The scored trial, once an attempt filled the slot.
    pub trial: Option<Trial>,
}

/// One run of the campaign command.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionEntry {
    /// From 0.
    pub index: u32,
    /// Its recording folder, relative to the campaign folder.
    pub folder: String,
}

/// The whole state. See the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CampaignState {
    /// The plan's fingerprint ([`LoadedPlan::fingerprint`]).
    pub fingerprint: String,
    /// Evaluation or collection.
    pub kind: Kind,
    /// Scene id.
    pub scene: String,
    /// What is evaluated (the policy spec).
    pub policy: String,
    /// The report's setting.
    pub setting: String,
    /// Every slot, in running order.
    pub slots: Vec<SlotState>,
    /// Every run of the command.
    pub sessions: Vec<SessionEntry>,
}

impl CampaignState {
    /// A new state for `plan`: every slot with its reset drawn from the scene's sampler.
    pub fn new(plan: &LoadedPlan, policy: &str, setting: &str) -> Result<CampaignState> {
        let slots = plan
            .slots
            .iter()
            .map(|s| {
                let seed = sim_twin::reset_sampler::eval_seed(plan.plan.seed, &s.task, u64::from(s.task_trial));
                let reset = sim_twin::reset_sampler::sample(&plan.scene, seed, &BTreeMap::new())
                    .with_context(|| format!("drawing the reset of {} trial {}", s.task, s.task_trial))?;
                Ok(SlotState {
                    task: s.task.clone(),
                    task_trial: s.task_trial,
                    seed,
                    reset: reset.offsets(),
                    attempts: Vec::new(),
                    trial: None,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(CampaignState {
            fingerprint: plan.fingerprint(),
            kind: plan.plan.kind,
            scene: plan.scene.spec.name.clone(),
            policy: policy.into(),
            setting: setting.into(),
            slots,
            sessions: Vec::new(),
        })
    }

    /// The state in `dir` if there is one (it must be of `plan`: the same fingerprint),
    /// with any attempt still running recorded as interrupted; otherwise a new one.
    pub fn resume_or_new(dir: &Path, plan: &LoadedPlan, policy: &str, setting: &str) -> Result<CampaignState> {
        let path = dir.join(STATE_FILE);
        if !path.exists() {
            return CampaignState::new(plan, policy, setting);
        }
        let size = std::fs::metadata(&path).with_context(|| format!("reading {}", path.display()))?.len();
        if size > MAX_STATE_BYTES {
            bail!("{}: {size} bytes, more than a campaign's state holds ({MAX_STATE_BYTES})", path.display());
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let mut state: CampaignState =
            serde_json::from_str(&text).with_context(|| format!("{}: not a campaign state", path.display()))?;
        if state.fingerprint != plan.fingerprint() {
            bail!(
                "{} holds a campaign of another plan (fingerprint {}, this plan's {}): give another --out, or \
                 restore the plan it was started with",
                dir.display(),
                state.fingerprint,
                plan.fingerprint()
            );
        }
        for slot in &mut state.slots {
            for a in &mut slot.attempts {
                if a.ended == Ended::Running {
                    a.ended = Ended::Interrupted;
                    a.note = "the campaign process ended during the trial".into();
                }
            }
        }
        Ok(state)
    }

    /// The first slot without a score, if any.
    pub fn next_pending(&self) -> Option<usize> {
        self.slots.iter().position(|s| s.trial.is_none())
    }

    /// Slots scored.
    pub fn scored(&self) -> usize {
        self.slots.iter().filter(|s| s.trial.is_some()).count()
    }

    /// Records the start of an attempt at `slot` in `session`.
    pub fn begin(&mut self, slot: usize, session: u32) {
        if let Some(s) = self.slots.get_mut(slot) {
            s.attempts.push(Attempt { session, ended: Ended::Running, note: String::new(), duration_s: 0.0 });
        }
    }

    /// Ends the running attempt at `slot`; fills the slot when the way it ended does.
    /// Returns whether it filled it.
    pub fn end(&mut self, slot: usize, ended: Ended, note: &str, duration_s: f64) -> bool {
        let (kind, scene) = (self.kind, self.scene.clone());
        let Some(s) = self.slots.get_mut(slot) else { return false };
        let Some(a) = s.attempts.last_mut().filter(|a| a.ended == Ended::Running) else { return false };
        (a.ended, a.note, a.duration_s) = (ended, note.into(), duration_s);
        if !ended.fills(kind) {
            return false;
        }
        s.trial = Some(Trial {
            scene,
            task: s.task.clone(),
            trial: s.task_trial,
            success: ended == Ended::Success,
            duration_s,
            seed: Some(s.seed),
            note: note.into(),
            source_in_target_m: None,
            reset: s.reset.clone(),
            reached: None,
        });
        true
    }

    /// The report of the trials scored so far, in running order (`embodirsi eval`'s format).
    pub fn report(&self) -> EvaluationReport {
        let trials = self.slots.iter().filter_map(|s| s.trial.clone()).collect();
        record::evaluation::summarize(&self.policy, &self.setting, trials)
    }

    /// Writes `campaign.json` alone, atomically (a trial's start changes no report).
    pub fn write_state(&self, dir: &Path) -> Result<()> {
        let path = dir.join(STATE_FILE);
        record::durable::write_atomic(&path, serde_json::to_string_pretty(self)?.as_bytes())
            .with_context(|| format!("writing {}", path.display()))
    }

    /// Writes `campaign.json`, `report.json`, `report.md` and `resets.png` (each trial
    /// over its source's reset range of `scene`, as `embodirsi eval` draws it) into `dir`,
    /// each file atomically.
    pub fn write(&self, dir: &Path, scene: &sim_twin::Scene) -> Result<()> {
        let put = |name: &str, bytes: &[u8]| {
            let path = dir.join(name);
            record::durable::write_atomic(&path, bytes).with_context(|| format!("writing {}", path.display()))
        };
        self.write_state(dir)?;
        let report = self.report();
        put("report.json", serde_json::to_string_pretty(&report)?.as_bytes())?;
        put("report.md", record::evaluation::markdown(&report).as_bytes())?;
        // The plot is drawn beside and renamed over the last one, like the files above.
        let (png, partial) = (dir.join("resets.png"), dir.join(".resets.png.partial"));
        if batch::reset_map::reset_map(&report, scene, &partial)? {
            std::fs::rename(&partial, &png).with_context(|| format!("writing {}", png.display()))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(kind: &str) -> LoadedPlan {
        let text = format!(
            "kind = \"{kind}\"\nrun_config = \"run.toml\"\nscene = \"s1\"\nsubtasks = [\"S1-1\", \"S1-2\"]\ntrials = 2\n"
        );
        LoadedPlan::from_toml_str(&text, Path::new("/nowhere")).unwrap()
    }

    /// Marks, faults and an interruption: only success and failure marks score an
    /// evaluation's slots, each slot once, on its own reset; the report's table is the
    /// one counted by hand.
    #[test]
    fn void_attempts_are_done_again_and_the_table_counts_each_slot_once() {
        let dir = tempfile::tempdir().unwrap();
        let p = plan("evaluation");
        let mut s = CampaignState::new(&p, "ws://policy", "robot").unwrap();
        assert_eq!(s.slots[0].seed, sim_twin::reset_sampler::eval_seed(0, "S1-1", 0), "eval --seed's resets");
        s.begin(0, 0);
        assert!(s.end(0, Ended::Success, "in the box", 4.0));
        s.begin(1, 0);
        assert!(!s.end(1, Ended::ReRecord, "bumped the table", 2.0));
        assert_eq!(s.next_pending(), Some(1), "a re-record does the slot again");
        s.begin(1, 0);
        assert!(!s.end(1, Ended::Fault, "estop", 1.0));
        s.begin(1, 0);
        s.write(dir.path(), &p.scene).unwrap();
        // Killed here: the resumed state shows the attempt interrupted and slot 1 pending.
        let mut r = CampaignState::resume_or_new(dir.path(), &p, "ws://policy", "robot").unwrap();
        assert_eq!(r.slots[1].attempts.last().unwrap().ended, Ended::Interrupted);
        assert_eq!(r.next_pending(), Some(1));
        r.begin(1, 1);
        assert!(r.end(1, Ended::Failure, "missed", 9.0));
        assert!(!r.end(1, Ended::Success, "twice", 9.0), "no attempt runs");
        for (slot, ended) in [(2, Ended::Failure), (3, Ended::Success)] {
            r.begin(slot, 1);
            assert!(r.end(slot, ended, "", 3.0));
        }
        assert_eq!(r.next_pending(), None);
        let report = r.report();
        assert_eq!(report.trials.len(), 4, "each slot once");
        // By hand: S1-1 1 of 2, S1-2 1 of 2; the scene's mean 50 %, SD 0.
        let per_task: Vec<_> = report.tasks.iter().map(|t| (t.task.as_str(), t.successes, t.trials)).collect();
        assert_eq!(per_task, [("S1-1", 1, 2), ("S1-2", 1, 2)]);
        assert_eq!(report.scenes[0].mean_percent, 50.0);
        assert_eq!(report.scenes[0].sd_percent, Some(0.0));
        assert_eq!(report.trials[1].reset, r.slots[1].reset, "a trial keeps its slot's reset");
        let other = LoadedPlan::from_toml_str(
            "run_config = \"run.toml\"\nscene = \"s1\"\nsubtasks = [\"S1-1\"]\ntrials = 2\n",
            Path::new("/nowhere"),
        )
        .unwrap();
        let e = CampaignState::resume_or_new(dir.path(), &other, "ws://policy", "robot").unwrap_err();
        assert!(e.to_string().contains("another plan"), "{e}");
    }

    #[test]
    fn a_collection_slot_is_filled_only_by_a_success() {
        let mut s = CampaignState::new(&plan("collection"), "operator", "robot").unwrap();
        s.begin(0, 0);
        assert!(!s.end(0, Ended::Failure, "dropped it", 5.0), "a failed episode stays in the dataset, not the quota");
        s.begin(0, 0);
        assert!(s.end(0, Ended::Success, "", 7.0));
        assert_eq!(s.next_pending(), Some(1));
    }
}
