//! Recording for EmbodiRSI: the episode model ([`episode`]) and LeRobot v3.0 datasets
//! ([`lerobot`]: a crash-safe writer, a reader for ours and LeRobot's own, validation).
//!
//! Recorders run outside the real-time path; they are fed from the control loop's
//! bounded queues. MCAP logs are still to come.
#![warn(missing_docs)]

pub mod episode;
pub mod error;
pub mod lerobot;
pub mod mcap_log;

pub use episode::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};
pub use error::{RecordError, Result};
