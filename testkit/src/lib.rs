//! Test support shared by the workspace's tests (a dev-dependency only):
//! - [`alloc`]: a global allocator that counts allocations while armed (the real-time
//!   path's "a tick allocates nothing");
//! - [`python`]: the project's own Python environments under `target/`, made on first
//!   use, so a test that checks our files with pyarrow, mcap, openpi-client or lcm needs
//!   nothing installed by hand;
//! - [`node`]: the Node.js modules of tests (Foxglove's WebSocket client), likewise;
//! - [`data`]: where the LeRobot-written datasets the readers are tested against live in
//!   the repository;
//! - [`bins`]: another package's binary, for a test that runs several;
//! - [`tiny`]: a two-task synthetic dataset and training settings small enough for a
//!   test to train the built-in policy in seconds.

pub use counting_alloc as alloc;
pub mod bins;
pub mod data;
pub mod node;
pub mod python;
pub mod slurm;
pub mod tiny;
