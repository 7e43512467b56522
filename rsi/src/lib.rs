//! The EmbodiRSI loop (paper sec. 3.3, Algorithm alg:evolution), in the twin.
//!
//! - `collect`: validated expert demonstrations into a LeRobot dataset, attempts in
//!   parallel, under a collection distribution.
//! - `monitor` (programmatic checks, or an external judge) and `monitored`: rollouts of
//!   the current policy watched at 5 Hz, proposing recoveries to the loop's gates.
//! - `recovery`: Collaborative Error Correction, a planned correction on the recovery port.
//! - `diagnosis`: the failures the monitor names and the reset subjects they point at.
//! - `attribution`: failures to reset subjects, the grid and the next collection
//!   distribution.
//! - `eval`: autonomous, policy-only evaluation with its reports and plots.
//! - `rounds`: the rounds and their resumable stages; `report`: the paper's tables.
//! - `sim_run`: `embodirsi sim`; `cameras`: observations and dataset frames from the twin.
//! - `scene_check`: `embodirsi scene check`, a lab's scene checked subtask by subtask.
//! - `shard`: one shard of an evaluation or a collection, for many machines.
//! - `bench`: the loop's own benchmarks (collection, learning).
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod attribution;
pub mod bench;
pub mod cameras;
pub mod collect;
pub mod diagnosis;
pub mod eval;
pub mod monitor;
pub mod monitored;
pub mod recovery;
pub mod report;
pub mod rounds;
pub mod scene_check;
pub mod scene_setup;
pub mod shard;
pub mod sim_run;
