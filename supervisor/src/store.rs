//! The durable workflow state: one SQLite database per run folder (`supervisor.db`, WAL,
//! so that a CLI or a second server reads it while the supervisor writes), holding the
//! workflow spec, every job (its skill, argv, the upstream jobs it read, its process and
//! its state) and an event log. Everything the supervisor decides is written here
//! before it acts on it, so a supervisor killed at any point restarts from it.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::skill::SkillId;

/// The database file of a run folder.
pub const DATABASE: &str = "supervisor.db";

/// Where a job is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    /// Recorded, its process not yet confirmed started.
    Starting,
    /// Its process runs.
    Running,
    /// Exited 0 and every required output validated.
    Succeeded,
    /// Exited non-zero, or an output failed its validator.
    Failed,
    /// Its process vanished without an exit status (the machine rebooted, it was killed
    /// with the supervisor's wrapper): the skill is scheduled again.
    Lost,
    /// Cancelled on request.
    Cancelled,
    /// Succeeded once, but an output no longer validates (or an upstream was redone):
    /// superseded by a later job of the skill.
    Stale,
}

impl JobState {
    fn as_str(self) -> &'static str {
        match self {
            JobState::Starting => "starting",
            JobState::Running => "running",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Lost => "lost",
            JobState::Cancelled => "cancelled",
            JobState::Stale => "stale",
        }
    }

    fn parse(s: &str) -> Option<JobState> {
        Some(match s {
            "starting" => JobState::Starting,
            "running" => JobState::Running,
            "succeeded" => JobState::Succeeded,
            "failed" => JobState::Failed,
            "lost" => JobState::Lost,
            "cancelled" => JobState::Cancelled,
            "stale" => JobState::Stale,
            _ => return None,
        })
    }

    /// True while the job may still produce its outputs.
    pub fn is_active(self) -> bool {
        matches!(self, JobState::Starting | JobState::Running)
    }
}

/// A job as stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct JobRecord {
    /// Job id (from 1, in start order).
    pub id: i64,
    /// The skill it runs.
    pub skill: SkillId,
    /// Its argv.
    pub argv: Vec<String>,
    /// The upstream jobs whose outputs it read: (skill, job id).
    pub inputs: Vec<(SkillId, i64)>,
    /// Its state.
    pub state: JobState,
    /// The wrapper process's pid, once started.
    pub pid: Option<i64>,
    /// Exit code, once exited.
    pub exit_code: Option<i64>,
    /// Why it failed, was lost or went stale.
    pub detail: Option<String>,
    /// Unix time it started, s.
    pub started_at: f64,
    /// Unix time it ended, s.
    pub ended_at: Option<f64>,
    /// Its folder (log, heartbeat, exit status).
    pub dir: PathBuf,
}

/// The run folder's database.
pub struct Store {
    conn: Connection,
    run: PathBuf,
}

/// Seconds since the Unix epoch.
pub fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

impl Store {
    /// Opens (or makes) the database of the run folder `run`.
    pub fn open(run: &Path) -> Result<Store> {
        let conn = Connection::open(run.join(DATABASE))?;
        // Another connection (the CLI beside a server) waits for a write instead of failing.
        conn.busy_timeout(std::time::Duration::from_secs(10))?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS workflow (
                 id INTEGER PRIMARY KEY CHECK (id = 1),
                 spec TEXT NOT NULL,
                 created_at REAL NOT NULL);
             CREATE TABLE IF NOT EXISTS jobs (
                 id INTEGER PRIMARY KEY AUTOINCREMENT,
                 skill TEXT NOT NULL,
                 argv TEXT NOT NULL,
                 inputs TEXT NOT NULL,
                 state TEXT NOT NULL,
                 pid INTEGER,
                 exit_code INTEGER,
                 detail TEXT,
                 started_at REAL NOT NULL,
                 ended_at REAL);
             CREATE TABLE IF NOT EXISTS events (
                 id INTEGER PRIMARY KEY AUTOINCREMENT,
                 at REAL NOT NULL,
                 job INTEGER,
                 message TEXT NOT NULL);",
        )?;
        Ok(Store { conn, run: run.into() })
    }

    /// The stored workflow spec (TOML text), if any.
    pub fn spec(&self) -> Result<Option<String>> {
        Ok(self.conn.query_row("SELECT spec FROM workflow WHERE id = 1", [], |r| r.get(0)).optional()?)
    }

    /// Stores the workflow spec (once per run folder).
    pub fn set_spec(&self, toml: &str) -> Result<()> {
        self.conn.execute("INSERT INTO workflow (id, spec, created_at) VALUES (1, ?1, ?2)", params![toml, now()])?;
        Ok(())
    }

    /// Replaces the stored spec with `toml`, the same workflow run otherwise (threads,
    /// live view); its creation time stays.
    pub fn update_spec(&self, toml: &str) -> Result<()> {
        self.conn.execute("UPDATE workflow SET spec = ?1 WHERE id = 1", params![toml])?;
        Ok(())
    }

    /// Records a new job of `skill` in [`JobState::Starting`] and returns it.
    pub fn insert_job(&self, skill: SkillId, argv: &[String], inputs: &[(SkillId, i64)]) -> Result<JobRecord> {
        let argv_json = serde_json::to_string(argv).unwrap_or_default();
        let inputs_json = serde_json::to_string(inputs).unwrap_or_default();
        self.conn.execute(
            "INSERT INTO jobs (skill, argv, inputs, state, started_at) VALUES (?1, ?2, ?3, 'starting', ?4)",
            params![skill.name(), argv_json, inputs_json, now()],
        )?;
        let id = self.conn.last_insert_rowid();
        self.job(id)
    }

    /// The job folder of job `id`.
    pub fn job_dir(&self, id: i64) -> PathBuf {
        self.run.join(".jobs").join(id.to_string())
    }

    /// Job `id`.
    pub fn job(&self, id: i64) -> Result<JobRecord> {
        self.conn
            .query_row(
                "SELECT id, skill, argv, inputs, state, pid, exit_code, detail, started_at, ended_at FROM jobs WHERE id = ?1",
                [id],
                |r| self.row(r),
            )
            .optional()?
            .ok_or(Error::UnknownJob(id))
    }

    fn row(&self, r: &rusqlite::Row<'_>) -> rusqlite::Result<JobRecord> {
        let id: i64 = r.get(0)?;
        let skill: String = r.get(1)?;
        let argv: String = r.get(2)?;
        let inputs: String = r.get(3)?;
        let state: String = r.get(4)?;
        // A row this module did not write (an edited database) is an error, not a guess.
        let bad = |column: usize, what: String| {
            rusqlite::Error::FromSqlConversionFailure(column, rusqlite::types::Type::Text, what.into())
        };
        Ok(JobRecord {
            id,
            skill: SkillId::parse(&skill).map_err(|e| bad(1, format!("job {id}: {e}")))?,
            argv: serde_json::from_str(&argv).map_err(|e| bad(2, format!("job {id}: argv: {e}")))?,
            inputs: serde_json::from_str(&inputs).map_err(|e| bad(3, format!("job {id}: inputs: {e}")))?,
            state: JobState::parse(&state).ok_or_else(|| bad(4, format!("job {id}: unknown state {state:?}")))?,
            pid: r.get(5)?,
            exit_code: r.get(6)?,
            detail: r.get(7)?,
            started_at: r.get(8)?,
            ended_at: r.get(9)?,
            dir: self.job_dir(id),
        })
    }

    /// Every job, in start order.
    pub fn jobs(&self) -> Result<Vec<JobRecord>> {
        let mut stmt = self.conn.prepare(
            "SELECT id, skill, argv, inputs, state, pid, exit_code, detail, started_at, ended_at FROM jobs ORDER BY id",
        )?;
        let rows = stmt.query_map([], |r| self.row(r))?;
        Ok(rows.collect::<rusqlite::Result<Vec<_>>>()?)
    }

    /// The newest job of `skill`, if any.
    pub fn latest(&self, skill: SkillId) -> Result<Option<JobRecord>> {
        let id: Option<i64> =
            self.conn.query_row("SELECT MAX(id) FROM jobs WHERE skill = ?1", [skill.name()], |r| r.get(0))?;
        id.map(|id| self.job(id)).transpose()
    }

    /// Records the wrapper's pid and marks the job running.
    pub fn set_running(&self, id: i64, pid: i64) -> Result<()> {
        self.conn.execute("UPDATE jobs SET state = 'running', pid = ?2 WHERE id = ?1", params![id, pid])?;
        Ok(())
    }

    /// Ends job `id` in `state`.
    pub fn finish(&self, id: i64, state: JobState, exit_code: Option<i64>, detail: Option<&str>) -> Result<()> {
        self.conn.execute(
            "UPDATE jobs SET state = ?2, exit_code = ?3, detail = ?4, ended_at = ?5 WHERE id = ?1",
            params![id, state.as_str(), exit_code, detail, now()],
        )?;
        Ok(())
    }

    /// Marks a succeeded job stale (its output no longer validates, or an upstream
    /// changed), with why.
    pub fn set_stale(&self, id: i64, why: &str) -> Result<()> {
        self.conn.execute("UPDATE jobs SET state = 'stale', detail = ?2 WHERE id = ?1", params![id, why])?;
        Ok(())
    }

    /// Appends to the event log.
    pub fn event(&self, job: Option<i64>, message: &str) -> Result<()> {
        self.conn.execute("INSERT INTO events (at, job, message) VALUES (?1, ?2, ?3)", params![now(), job, message])?;
        Ok(())
    }

    /// The event log: (unix time, job, message), oldest first.
    pub fn events(&self) -> Result<Vec<(f64, Option<i64>, String)>> {
        let mut stmt = self.conn.prepare("SELECT at, job, message FROM events ORDER BY id")?;
        let rows = stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?;
        Ok(rows.collect::<rusqlite::Result<Vec<_>>>()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skill::SkillKind;

    #[test]
    fn jobs_and_their_states_outlive_the_connection() {
        let dir = tempfile::tempdir().unwrap();
        {
            let store = Store::open(dir.path()).unwrap();
            store.set_spec("scene = \"s3\"\n").unwrap();
            assert!(store.set_spec("again").is_err(), "one workflow per run folder");
            let job = store
                .insert_job(SkillId::r0(SkillKind::Train), &["train".into()], &[(SkillId::r0(SkillKind::Motion), 1)])
                .unwrap();
            assert_eq!(job.state, JobState::Starting);
            store.set_running(job.id, 4242).unwrap();
            store.event(Some(job.id), "started").unwrap();
        }
        let store = Store::open(dir.path()).unwrap();
        assert_eq!(store.spec().unwrap().as_deref(), Some("scene = \"s3\"\n"));
        let job = store.latest(SkillId::r0(SkillKind::Train)).unwrap().unwrap();
        assert_eq!(
            (job.state, job.pid, job.inputs.clone()),
            (JobState::Running, Some(4242), vec![(SkillId::r0(SkillKind::Motion), 1)])
        );
        store.finish(job.id, JobState::Succeeded, Some(0), None).unwrap();
        assert_eq!(store.job(job.id).unwrap().state, JobState::Succeeded);
        assert!(matches!(store.job(99), Err(Error::UnknownJob(99))));
        assert_eq!(store.events().unwrap().len(), 1);
    }
}
