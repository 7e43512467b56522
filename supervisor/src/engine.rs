//! The supervisor: eligibility, completion and repair over the skill graph, with every
//! decision in the run folder's database.
//!
//! - A skill is *valid* when its newest job succeeded, read the upstream jobs that are
//!   valid now, and every required output still passes its validator (looked at now,
//!   not remembered).
//! - A skill is *ready* when every skill it needs is valid and it is not beyond the
//!   requested boundary (paper, eq. K_ready).
//! - A job *completes* only when it exited 0 and every output validated (eq. Complete).
//! - Running to a boundary redoes the earliest skill that is not valid and, since their
//!   inputs then change, the skills that read it, directly or not; the other valid ones
//!   are kept. A skill's old outputs are moved aside under `.superseded/`, never deleted.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::job::{self, Liveness};
use crate::skill::{self, Skill, SkillId};
use crate::spec::WorkflowSpec;
use crate::store::{JobRecord, JobState, Store};

/// The human-readable copy of the spec in a run folder.
pub const WORKFLOW_FILE: &str = "workflow.toml";
/// Where a redone skill's old outputs go.
pub const SUPERSEDED: &str = ".superseded";
/// How often a waiting supervisor looks at its jobs.
pub const POLL: Duration = Duration::from_millis(200);
/// How long a job recorded as starting may take to write its pid before it counts as lost.
pub const START_GRACE: Duration = Duration::from_secs(10);
/// How long a stalled or cancelled job has after SIGTERM before SIGKILL.
pub const STOP_GRACE: Duration = Duration::from_secs(5);
/// The share of one core a job's processes must use over the stall time, when its log
/// does not grow, not to count as stalled.
pub const STALL_CPU_SHARE: f64 = 0.01;

/// Where a skill stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Done, and its outputs validate now.
    Valid,
    /// A job of it runs.
    Running,
    /// Ready to run (or waiting for a skill it needs).
    Pending,
    /// Its newest job failed (the next run retries it).
    Failed,
    /// It succeeded once, but an output fails its validator now or an upstream changed.
    Invalid,
}

/// One row of a plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SkillStatus {
    /// The skill.
    pub skill: SkillId,
    /// Where it stands.
    pub status: Status,
    /// Its newest job.
    pub job: Option<i64>,
    /// Why it is not valid.
    pub detail: Option<String>,
}

/// What one scheduling step did.
#[derive(Clone, Debug, PartialEq)]
pub enum Step {
    /// Started this job.
    Started(JobRecord),
    /// A job runs; nothing to start.
    Waiting(i64),
    /// Every skill to the boundary is valid.
    Done,
}

/// What the supervisor tells a watcher.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A job started.
    Started(JobRecord),
    /// A job ended (succeeded, failed, lost).
    Ended(JobRecord),
    /// A restart found this job and what it decided.
    Reconciled(JobRecord, String),
}

/// The supervisor of one run folder.
pub struct Supervisor {
    run: PathBuf,
    program: PathBuf,
    store: Store,
    spec: WorkflowSpec,
    skills: Vec<Skill>,
    children: HashMap<i64, Child>,
    /// Per running job, the last time it showed work ([`Progress`]).
    progress: HashMap<i64, Progress>,
}

/// When a running job last showed work (its log grew, or its processes used
/// [`STALL_CPU_SHARE`] of a core over the stall time) and what it had done then.
#[derive(Clone, Copy, Debug)]
struct Progress {
    /// Unix time, s.
    at: f64,
    /// When it was last looked at, unix time, s.
    checked: f64,
    log_len: u64,
    cpu_s: f64,
}

/// The first top-level field in which two specs differ.
fn first_difference(a: &WorkflowSpec, b: &WorkflowSpec) -> String {
    let (a, b) = (serde_json::to_value(a).unwrap_or_default(), serde_json::to_value(b).unwrap_or_default());
    if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
        for (k, v) in a {
            if b.get(k) != Some(v) {
                return k.clone();
            }
        }
    }
    "the spec".into()
}

impl Supervisor {
    /// Makes the run folder `run` for `spec`, or opens it when it already holds the same
    /// workflow ([`Error::OtherWorkflow`] when it holds another). `program` is the
    /// `embodirsi` binary the skills' jobs run.
    pub fn create(run: &Path, spec: &WorkflowSpec, program: &Path) -> Result<(Supervisor, Vec<Event>)> {
        spec.check()?;
        std::fs::create_dir_all(run).map_err(|e| Error::io(run, e))?;
        let store = Store::open(run)?;
        match store.spec()? {
            Some(text) => {
                let stored = WorkflowSpec::from_toml(&text, &run.join(WORKFLOW_FILE))?;
                if stored.identity() != spec.identity() {
                    return Err(Error::OtherWorkflow {
                        path: run.into(),
                        field: first_difference(&spec.identity(), &stored.identity()),
                    });
                }
                if &stored != spec {
                    // The same workflow, watched or run otherwise (threads, live view).
                    let text = spec.to_toml();
                    let file = run.join(WORKFLOW_FILE);
                    std::fs::write(&file, &text).map_err(|e| Error::io(&file, e))?;
                    store.update_spec(&text)?;
                }
            }
            None => {
                let text = spec.to_toml();
                let file = run.join(WORKFLOW_FILE);
                std::fs::write(&file, &text).map_err(|e| Error::io(&file, e))?;
                store.set_spec(&text)?;
            }
        }
        drop(store);
        Supervisor::open(run, program)
    }

    /// Opens the run folder `run` and reconciles its jobs (see [`crate::job`]).
    pub fn open(run: &Path, program: &Path) -> Result<(Supervisor, Vec<Event>)> {
        let mut sup = Supervisor::attach(run, program)?;
        let events = sup.reconcile()?;
        Ok((sup, events))
    }

    /// Opens the run folder `run` without reconciling its jobs: a reader beside the
    /// supervisor that runs them.
    pub fn attach(run: &Path, program: &Path) -> Result<Supervisor> {
        if !run.join(crate::store::DATABASE).exists() {
            return Err(Error::NoWorkflow(run.into()));
        }
        let store = Store::open(run)?;
        let text = store.spec()?.ok_or_else(|| Error::NoWorkflow(run.into()))?;
        let spec = WorkflowSpec::from_toml(&text, &run.join(WORKFLOW_FILE))?;
        let skills = skill::workflow(&spec, run)?;
        let (children, progress) = (HashMap::new(), HashMap::new());
        Ok(Supervisor { run: run.into(), program: program.into(), store, spec, skills, children, progress })
    }

    /// The workflow.
    pub fn spec(&self) -> &WorkflowSpec {
        &self.spec
    }

    /// The run folder.
    pub fn run_dir(&self) -> &Path {
        &self.run
    }

    /// The skills, in dependency order.
    pub fn skills(&self) -> &[Skill] {
        &self.skills
    }

    /// The workflow's skill named `name` (`train`, `r1/eval`), or
    /// [`Error::UnknownSkill`] naming the workflow's skills.
    pub fn skill(&self, name: &str) -> Result<SkillId> {
        SkillId::parse(name).ok().filter(|id| self.skills.iter().any(|s| s.id == *id)).ok_or_else(|| self.unknown(name))
    }

    /// The workflow's goal: its last skill (`compare` after rounds, R0's evaluation
    /// without).
    pub fn goal(&self) -> SkillId {
        self.skills.last().map_or(SkillId::r0(crate::skill::SkillKind::Eval), |s| s.id)
    }

    fn unknown(&self, name: &str) -> Error {
        Error::UnknownSkill { name: name.into(), known: self.skills.iter().map(|s| s.id.name()).collect() }
    }

    /// Every job, in start order.
    pub fn jobs(&self) -> Result<Vec<JobRecord>> {
        self.store.jobs()
    }

    /// Job `id`.
    pub fn job(&self, id: i64) -> Result<JobRecord> {
        self.store.job(id)
    }

    /// The event log: (unix time, job, message).
    pub fn events(&self) -> Result<Vec<(f64, Option<i64>, String)>> {
        self.store.events()
    }

    /// After a restart: each job the database says is starting or running is looked up
    /// in its folder: exited (its outputs are validated now), alive (reattached) or lost.
    fn reconcile(&mut self) -> Result<Vec<Event>> {
        let mut events = Vec::new();
        for job in self.store.jobs()?.into_iter().filter(|j| j.state.is_active()) {
            let mut live = job::liveness(&job.dir);
            // A job recorded just before a crash may not have written its pid yet.
            let young = || crate::store::now() - job.started_at < START_GRACE.as_secs_f64();
            while live == Liveness::Gone && job::wrapper_pid(&job.dir).is_none() && young() {
                std::thread::sleep(POLL);
                live = job::liveness(&job.dir);
            }
            let what = match live {
                Liveness::Exited(status) => {
                    let ended = self.complete(&job, status)?;
                    format!("exited while the supervisor was away ({}): {:?}", status.describe(), ended.state)
                }
                Liveness::Alive => {
                    if let Some((pid, _)) = job::wrapper_pid(&job.dir) {
                        self.store.set_running(job.id, pid)?;
                    }
                    "still running: reattached".to_string()
                }
                Liveness::Gone => {
                    let why = "its process is gone without an exit status; the skill is scheduled again";
                    self.store.finish(job.id, JobState::Lost, None, Some(why))?;
                    format!("lost: {why}")
                }
            };
            self.store.event(Some(job.id), &format!("reconciled after a restart: {what}"))?;
            events.push(Event::Reconciled(self.store.job(job.id)?, what));
        }
        Ok(events)
    }

    /// Ends `job` after its process exited with `status`: succeeded only with exit code 0
    /// and every output valid.
    fn complete(&mut self, job: &JobRecord, status: job::ExitStatus) -> Result<JobRecord> {
        let code = status.code.map(i64::from);
        if !status.success() {
            self.store.finish(job.id, JobState::Failed, code, Some(&status.describe()))?;
        } else {
            match self.invalid_output(job.skill) {
                Some(why) => {
                    self.store.finish(job.id, JobState::Failed, code, Some(&format!("exit code 0, but {why}")))?
                }
                None => self.store.finish(job.id, JobState::Succeeded, code, None)?,
            }
        }
        self.children.remove(&job.id);
        let ended = self.store.job(job.id)?;
        self.store.event(Some(job.id), &format!("{} {:?}", job.skill, ended.state))?;
        Ok(ended)
    }

    /// The first required output of `skill` that fails its validator, and why.
    fn invalid_output(&self, skill: SkillId) -> Option<String> {
        let s = self.skills.iter().find(|s| s.id == skill)?;
        s.outputs.iter().find_map(|o| {
            o.artifact.validate(&o.path).err().map(|why| format!("its {} is invalid: {why}", o.artifact.type_name()))
        })
    }

    /// Looks at the active jobs: the ones that ended are completed, the vanished lost.
    pub fn poll(&mut self) -> Result<Vec<Event>> {
        let mut events = Vec::new();
        for job in self.store.jobs()?.into_iter().filter(|j| j.state.is_active()) {
            // Reap our own child, so that it is not left a zombie that reads as alive; while
            // it runs, it is alive whatever its folder says yet.
            let ours_running = self.children.get_mut(&job.id).is_some_and(|child| matches!(child.try_wait(), Ok(None)));
            match job::liveness(&job.dir) {
                Liveness::Alive => {
                    if let Some(why) = self.stalled(&job) {
                        self.store.finish(job.id, JobState::Failed, None, Some(&why))?;
                        self.store.event(Some(job.id), &why)?;
                        job::stop_job(&job.dir, STOP_GRACE);
                        if let Some(mut child) = self.children.remove(&job.id) {
                            let _ = child.wait();
                        }
                        self.progress.remove(&job.id);
                        events.push(Event::Ended(self.store.job(job.id)?));
                    }
                }
                Liveness::Exited(status) => events.push(Event::Ended(self.complete(&job, status)?)),
                // Its wrapper has not written its pid yet: our child that still runs (its
                // first durable write can take seconds on a loaded disk), or one started a
                // moment ago by a supervisor before a restart.
                Liveness::Gone if ours_running => {}
                Liveness::Gone
                    if job::wrapper_pid(&job.dir).is_none()
                        && crate::store::now() - job.started_at < START_GRACE.as_secs_f64() => {}
                Liveness::Gone => {
                    let why = "its process is gone without an exit status";
                    self.store.finish(job.id, JobState::Lost, None, Some(why))?;
                    self.store.event(Some(job.id), why)?;
                    self.children.remove(&job.id);
                    events.push(Event::Ended(self.store.job(job.id)?));
                }
            }
        }
        Ok(events)
    }

    /// Why running `job` counts as stalled (see [`WorkflowSpec::stall_minutes`]), or
    /// `None` while it shows work. Its progress is measured from when this supervisor
    /// first saw it (a restart gives a job the whole stall time again).
    fn stalled(&mut self, job: &JobRecord) -> Option<String> {
        let stall_s = self.spec.stall_minutes * 60.0;
        if stall_s <= 0.0 {
            return None;
        }
        let at = crate::store::now();
        // Reading every process's CPU time once a second is enough.
        if self.progress.get(&job.id).is_some_and(|p| at - p.checked < 1.0) {
            return None;
        }
        let now =
            Progress { at, checked: at, log_len: job::log_len(&job.dir), cpu_s: job::session_cpu_seconds(&job.dir)? };
        let last = self.progress.entry(job.id).or_insert(now);
        last.checked = at;
        let last = *last;
        if now.log_len != last.log_len || now.cpu_s - last.cpu_s >= STALL_CPU_SHARE * stall_s {
            self.progress.insert(job.id, now);
            return None;
        }
        (now.at - last.at >= stall_s).then(|| {
            format!(
                "stalled: no output and {:.2} CPU-s in {:.0} s (under {} % of a core; stall_minutes = {}); stopped",
                now.cpu_s - last.cpu_s,
                now.at - last.at,
                STALL_CPU_SHARE * 100.0,
                self.spec.stall_minutes
            )
        })
    }

    /// The skills a run to `boundary` covers, in dependency order: every skill of R0 and
    /// of the boundary's arm up to it, and every skill it reads, directly or not (the
    /// comparison reads both arms). So `r2/eval` is the RSI loop to round 2 with R0's
    /// evaluation, `static/r2/eval` the static baseline's, `compare` the whole workflow.
    pub fn covered(&self, boundary: SkillId) -> Vec<SkillId> {
        let mut read: std::collections::HashSet<SkillId> = [boundary].into();
        for s in self.skills.iter().rev() {
            if read.contains(&s.id) {
                read.extend(s.needs.iter().copied());
            }
        }
        let in_order = |s: SkillId| s <= boundary && (s.round == 0 || s.arm == boundary.arm);
        self.skills.iter().map(|s| s.id).filter(|&s| read.contains(&s) || in_order(s)).collect()
    }

    /// Where every skill the run to `boundary` covers ([`Self::covered`]) stands, in
    /// dependency order.
    pub fn plan(&self, boundary: SkillId) -> Result<Vec<SkillStatus>> {
        let mut valid: HashMap<SkillId, i64> = HashMap::new();
        let mut rows = Vec::new();
        let covered = self.covered(boundary);
        for s in self.skills.iter().filter(|s| covered.contains(&s.id)) {
            let latest = self.store.latest(s.id)?;
            let row = |status, detail: Option<String>| SkillStatus {
                skill: s.id,
                status,
                job: latest.as_ref().map(|j| j.id),
                detail,
            };
            let waits_for = s.needs.iter().find(|n| !valid.contains_key(n));
            rows.push(match &latest {
                None => row(Status::Pending, waits_for.map(|n| format!("waits for {n}"))),
                Some(j) if j.state.is_active() => {
                    let beat =
                        job::last_heartbeat(&j.dir).map(|t| format!("heartbeat {:.1} s ago", crate::store::now() - t));
                    row(Status::Running, beat)
                }
                Some(j) if j.state == JobState::Succeeded => {
                    let upstream_changed = j.inputs.iter().find(|(k, id)| valid.get(k) != Some(id));
                    match (waits_for, upstream_changed, self.invalid_output(s.id)) {
                        (Some(n), _, _) => row(Status::Invalid, Some(format!("{n}, which it read, is not valid"))),
                        (None, Some((k, _)), _) => row(Status::Invalid, Some(format!("{k} was redone since it ran"))),
                        (None, None, Some(why)) => row(Status::Invalid, Some(why)),
                        (None, None, None) => {
                            valid.insert(s.id, j.id);
                            row(Status::Valid, None)
                        }
                    }
                }
                Some(j) if j.state == JobState::Failed => row(Status::Failed, j.detail.clone()),
                Some(j) => row(Status::Pending, j.detail.clone()),
            });
        }
        Ok(rows)
    }

    /// One scheduling step towards `boundary`: completes what ended, then starts the
    /// earliest skill that is not valid, unless a job runs.
    pub fn step(&mut self, boundary: SkillId) -> Result<Step> {
        self.poll()?;
        // One job at a time; while it runs, the others' artifacts are not validated again.
        let covered = self.covered(boundary);
        if let Some(active) = self.store.jobs()?.into_iter().find(|j| j.state.is_active() && covered.contains(&j.skill))
        {
            return Ok(Step::Waiting(active.id));
        }
        let plan = self.plan(boundary)?;
        let Some(first) = plan.iter().find(|r| r.status != Status::Valid) else {
            return Ok(Step::Done);
        };
        if first.status == Status::Running {
            return Ok(Step::Waiting(first.job.unwrap_or_default()));
        }
        let kind = first.skill;
        let skill = self.skills.iter().find(|s| s.id == kind).cloned().ok_or_else(|| self.unknown(&kind.name()))?;
        // The upstream valid jobs it reads (every skill before it is valid).
        let inputs: Vec<(SkillId, i64)> = skill
            .needs
            .iter()
            .filter_map(|n| plan.iter().find(|r| r.skill == *n).and_then(|r| r.job).map(|id| (*n, id)))
            .collect();
        if first.status == Status::Invalid
            && let Some(id) = first.job
        {
            self.store.set_stale(id, first.detail.as_deref().unwrap_or("invalid"))?;
        }
        let job = self.store.insert_job(kind, &skill.argv, &inputs)?;
        self.set_aside(kind, job.id)?;
        let child = job::spawn(&self.program, &job.dir, &skill.argv, skill.server.as_deref());
        match child {
            Ok(child) => {
                self.store.set_running(job.id, i64::from(child.id()))?;
                self.children.insert(job.id, child);
                self.store.event(Some(job.id), &format!("started {kind}"))?;
            }
            Err(e) => {
                self.store.finish(job.id, JobState::Failed, None, Some(&e.to_string()))?;
            }
        }
        Ok(Step::Started(self.store.job(job.id)?))
    }

    /// Moves the skill's output folder aside before job `job` writes a new one.
    fn set_aside(&self, kind: SkillId, job: i64) -> Result<()> {
        let dir = kind.dir(&self.run);
        if dir.exists() {
            let aside = self.run.join(SUPERSEDED);
            std::fs::create_dir_all(&aside).map_err(|e| Error::io(&aside, e))?;
            let to = aside.join(format!("{}-before-job-{job}", kind.name().replace('/', "-")));
            std::fs::rename(&dir, &to).map_err(|e| Error::io(&dir, e))?;
            self.store.event(Some(job), &format!("moved the old {kind} outputs to {}", to.display()))?;
        }
        Ok(())
    }

    /// Runs the workflow to `boundary`, telling `on_event` what happens; returns the plan
    /// at the end. A job this call started that fails ends it with
    /// [`Error::SkillFailed`] (a later run retries the skill).
    pub fn run_to(&mut self, boundary: SkillId, on_event: &mut dyn FnMut(&Event)) -> Result<Vec<SkillStatus>> {
        let mut started: Vec<i64> = Vec::new();
        loop {
            for id in &started {
                let j = self.store.job(*id)?;
                if j.state == JobState::Cancelled {
                    return Err(Error::SkillFailed {
                        skill: j.skill.name(),
                        job: j.id,
                        reason: "cancelled".into(),
                        log: job::log_path(&j.dir),
                    });
                }
            }
            for e in self.poll()? {
                on_event(&e);
                if let Event::Ended(j) = &e
                    && started.contains(&j.id)
                    && j.state != JobState::Succeeded
                {
                    return Err(Error::SkillFailed {
                        skill: j.skill.name(),
                        job: j.id,
                        reason: j.detail.clone().unwrap_or_else(|| format!("{:?}", j.state)),
                        log: job::log_path(&j.dir),
                    });
                }
            }
            match self.step(boundary)? {
                Step::Done => return self.plan(boundary),
                Step::Started(j) => {
                    on_event(&Event::Started(j.clone()));
                    if j.state == JobState::Failed {
                        return Err(Error::SkillFailed {
                            skill: j.skill.name(),
                            job: j.id,
                            reason: j.detail.unwrap_or_default(),
                            log: job::log_path(&j.dir),
                        });
                    }
                    started.push(j.id);
                }
                Step::Waiting(_) => std::thread::sleep(POLL),
            }
        }
    }

    /// Cancels job `id` if it is active (its process group gets SIGTERM, and SIGKILL
    /// after [`STOP_GRACE`]).
    pub fn cancel(&mut self, id: i64) -> Result<JobRecord> {
        let job = self.store.job(id)?;
        if job.state.is_active() {
            self.store.finish(id, JobState::Cancelled, None, Some("cancelled on request"))?;
            job::stop_job(&job.dir, STOP_GRACE);
            if let Some(mut child) = self.children.remove(&id) {
                let _ = child.wait();
            }
            self.store.event(Some(id), "cancelled")?;
        }
        self.store.job(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_running_child_that_is_slow_to_write_its_pid_is_not_lost() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        // A wrapper that takes longer than the start grace before its first write (as a
        // durable write can on a loaded disk), then exits 0 without making the output.
        let wrapper = dir.path().join("slow-wrapper");
        let wait = START_GRACE.as_secs() + 2;
        let script = format!("#!/bin/sh\nsleep {wait}\necho '{{\"code\":0,\"signal\":null}}' > \"$4/exit.json\"\n");
        std::fs::write(&wrapper, script).unwrap();
        std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o755)).unwrap();
        let mut spec = WorkflowSpec::new("s3");
        spec.task = Some("S3-2".into());
        let (mut sup, _) = Supervisor::create(&dir.path().join("run"), &spec, &wrapper).unwrap();
        let Step::Started(job) = sup.step(sup.goal()).unwrap() else { panic!("nothing started") };
        while sup.job(job.id).unwrap().state.is_active() {
            sup.poll().unwrap();
            std::thread::sleep(POLL);
        }
        let ended = sup.job(job.id).unwrap();
        assert_eq!(ended.state, JobState::Failed, "{ended:?}");
        assert!(ended.detail.as_deref().unwrap().starts_with("exit code 0, but its scene check"), "{ended:?}");
    }

    #[test]
    fn a_boundary_covers_r0_its_arm_up_to_it_and_what_it_reads() {
        let dir = tempfile::tempdir().unwrap();
        let mut spec = WorkflowSpec::new("s3");
        spec.task = Some("S3-2".into());
        spec.rounds = 2;
        spec.round.static_baseline = true;
        let (sup, _) = Supervisor::create(dir.path(), &spec, Path::new("embodirsi")).unwrap();
        assert_eq!(sup.goal(), SkillId::COMPARE);
        let names = |b: &str| -> Vec<String> { sup.covered(sup.skill(b).unwrap()).iter().map(|s| s.name()).collect() };
        assert_eq!(names("compare").len(), sup.skills().len(), "the goal is the whole workflow");
        let r1 = names("r1/eval");
        assert_eq!(r1[..7], ["scene", "config", "grasp", "capture", "motion", "train", "eval"]);
        assert!(r1.iter().all(|n| !n.starts_with("static/") && !n.starts_with("r2/")), "{r1:?}");
        assert_eq!(r1.last().unwrap(), "r1/eval");
        let baseline = names("static/r2/eval");
        assert!(baseline.iter().all(|n| !n.starts_with("r1/") && !n.starts_with("r2/")), "{baseline:?}");
        assert!(baseline.contains(&"eval".to_string()) && baseline.contains(&"static/r1/eval".to_string()));
        // A skill of round 1 that round 2 does not read stays out of a round-2 run of the
        // other arm; one it reads is in.
        let adaptive = names("r2/train");
        assert!(adaptive.contains(&"r1/eval".to_string()) && !adaptive.contains(&"static/r1/train".to_string()));
        assert!(matches!(sup.skill("static/r3/eval"), Err(Error::UnknownSkill { .. })));
    }

    #[test]
    fn a_run_folder_resumes_with_other_threads_or_live_view_but_not_another_workflow() {
        let dir = tempfile::tempdir().unwrap();
        let spec = WorkflowSpec::new("s3");
        drop(Supervisor::create(dir.path(), &spec, Path::new("embodirsi")).unwrap());
        let watched = WorkflowSpec {
            threads: Some(1),
            live: Some(crate::spec::LiveSpec { bind: "127.0.0.1:8765".into(), wait_s: 0.0 }),
            ..spec.clone()
        };
        let (sup, _) = Supervisor::create(dir.path(), &watched, Path::new("embodirsi")).unwrap();
        assert_eq!(sup.spec(), &watched);
        let text = std::fs::read_to_string(dir.path().join(WORKFLOW_FILE)).unwrap();
        assert_eq!(WorkflowSpec::from_toml(&text, Path::new("w")).unwrap(), watched);
        drop(sup);
        let other = WorkflowSpec { seed: 7, ..spec };
        match Supervisor::create(dir.path(), &other, Path::new("embodirsi")) {
            Err(Error::OtherWorkflow { field, .. }) => assert_eq!(field, "seed"),
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("another workflow was accepted"),
        }
    }
}
