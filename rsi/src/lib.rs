//! The EmbodiRSI learning loop and the `embodirsi` command line.
//!
//! This crate grows issue by issue (collection, monitor, recovery, attribution,
//! datasets, training, evaluation). Today it holds the benchmarks of the control core.
#![warn(missing_docs)]

pub mod bench;
