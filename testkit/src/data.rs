//! The LeRobot-written datasets of `testkit/data/` (see its README: written by the
//! `lerobot` package 0.4.4 in the ALOHA layout).

use std::path::PathBuf;

/// `aloha-tiny-image`: PNG images inside the parquet files.
pub const IMAGE_DATASET: &str = "aloha-tiny-image";
/// `aloha-tiny-video`: AV1 MP4 videos.
pub const VIDEO_DATASET: &str = "aloha-tiny-video";

/// The root of the LeRobot-written dataset `name` ([`IMAGE_DATASET`] or [`VIDEO_DATASET`]).
pub fn lerobot_written(name: &str) -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data").join(name);
    assert!(root.join("meta/info.json").is_file(), "no LeRobot test dataset at {}", root.display());
    root
}
