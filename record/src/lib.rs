//! Recording for EmbodiRSI: the episode model ([`episode`]), LeRobot v3.0 datasets
//! ([`lerobot`]: a crash-safe streaming writer with PNG encoding on worker threads and
//! commits on their own thread, a reader for ours and LeRobot's own, validation, merge)
//! and MCAP logs with Foxglove schemas ([`mcap_log`]; the topics, schemas and messages in
//! [`log_messages`], which the live view shares).
//!
//! Recorders run outside the real-time path; they are fed from the control loop's
//! bounded queues.
#![warn(missing_docs)]

pub mod bench;
pub mod durable;
pub mod episode;
pub mod error;
pub mod evaluation;
pub mod lerobot;
pub mod log_messages;
pub mod mcap_log;

pub use episode::{
    CameraImage, DataSource, EpisodeEvent, EpisodeEventKind, EpisodeMeta, FrameTiming, OBJECT_POSE_LEN, RecordedFrame,
};
pub use error::{RecordError, Result};
