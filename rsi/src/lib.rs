//! The EmbodiRSI learning loop and the `embodirsi` command line.
//!
//! This crate grows issue by issue (collection, monitor, recovery, attribution,
//! datasets, training, evaluation). Today it runs the control loop against the twin
//! (`twin_run`) and holds the benchmarks.
#![warn(missing_docs)]

pub mod bench;
pub mod collect;
pub mod eval;
pub mod learner;
pub mod twin_run;
