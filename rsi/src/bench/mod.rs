//! Benchmarks behind `embodirsi bench ...`: each prints a table and, last on stdout, one JSON line.

pub mod bridge;
pub mod collect;
pub mod control_loop;
pub mod learn;
pub mod record;
pub mod render;
pub mod sim;
