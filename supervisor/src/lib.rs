//! The EmbodiRSI supervisor (paper, appendix "Supervisor scheduling and output
//! validation"): the scene-to-policy workflow as a graph of typed [`skill`]s, each with
//! the validators of its required outputs ([`artifact`]); the workflow state and its
//! jobs in SQLite ([`store`]); jobs as child processes that survive the supervisor
//! ([`job`]), an external checkpoint's [`probe`]; eligibility, completion and repair ([`engine`]); and the [`mcp`] server an
//! agent drives it through.

pub mod artifact;
pub mod engine;
pub mod error;
pub mod job;
pub mod mcp;
pub mod probe;
pub mod skill;
pub mod spec;
pub mod store;

pub use engine::{Event, SkillStatus, Status, Step, Supervisor};
pub use error::{Error, Result};
pub use skill::{SkillId, SkillKind};
pub use spec::WorkflowSpec;
pub use store::{JobRecord, JobState};
