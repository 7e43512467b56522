//! The loop's own benchmarks behind `embodirsi bench collect|learn` (the lower crates
//! hold theirs: `control::bench`, `sim_twin::bench`, `record::bench`,
//! `policy_bridge::bench`): each prints a table and, last on stdout, one JSON line.

pub mod collect;
pub mod learn;
