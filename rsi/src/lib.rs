//! The EmbodiRSI learning loop and the `embodirsi` command line.
//!
//! Where each part of the loop lives: validated demonstrations (`collect`), the rollout
//! monitor (`monitor`), Collaborative Error Correction (`recovery`), failure attribution,
//! the grid and the collection distribution (`attribution`), the built-in learner, value
//! model and advantage labels (`learner`), autonomous evaluation (`eval`), the rounds
//! that tie them together (`rounds`) and their reports (`report`); `sim_run` runs the
//! control loop against the twin, `bench` holds the benchmarks, `malloc_tuning` the allocator settings the batch jobs run with.
#![warn(missing_docs)]

pub mod attribution;
pub mod bench;
pub mod cameras;
pub mod collect;
pub mod eval;
pub mod monitor;
pub mod monitored;
pub mod recovery;
pub mod report;
pub mod rounds;
pub mod sim_run;
