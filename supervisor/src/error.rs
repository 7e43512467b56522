//! The supervisor's errors: each names what was wrong, so that an MCP client gets a
//! typed error naming the field and a person a sentence.

use std::path::PathBuf;

/// A supervisor error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A field of the workflow (or of a request) is invalid.
    #[error("{field}: {reason}")]
    InvalidSpec {
        /// The field, as a TOML / JSON path.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// No skill of that name in the workflow.
    #[error("unknown skill {name:?}; the workflow's skills are {known:?}")]
    UnknownSkill {
        /// The name asked for.
        name: String,
        /// The skills there are, in order.
        known: Vec<String>,
    },
    /// No job of that id.
    #[error("no job {0} in this run")]
    UnknownJob(i64),
    /// The run folder already holds another workflow.
    #[error("{}: the run folder holds another workflow (its workflow.toml differs in {field}); use a new folder", path.display())]
    OtherWorkflow {
        /// The run folder.
        path: PathBuf,
        /// The first field that differs.
        field: String,
    },
    /// No workflow in the folder.
    #[error("{}: no workflow here (make one with `embodirsi workflow init` or the `init` tool)", .0.display())]
    NoWorkflow(PathBuf),
    /// A skill's job ran and failed (exit code or an invalid output).
    #[error("skill {skill} failed (job {job}): {reason}; its log: {}", log.display())]
    SkillFailed {
        /// The skill.
        skill: String,
        /// The job.
        job: i64,
        /// Why: the exit status, or which output is invalid and why.
        reason: String,
        /// The job's log file.
        log: PathBuf,
    },
    /// The workflow database.
    #[error("the workflow database: {0}")]
    Store(#[from] rusqlite::Error),
    /// A file.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        cause: std::io::Error,
    },
}

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, cause: std::io::Error) -> Self {
        Error::Io { path: path.into(), cause }
    }
}

/// The supervisor's result.
pub type Result<T, E = Error> = std::result::Result<T, E>;
