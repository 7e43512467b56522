//! LeRobot v3.0 datasets: `meta/info.json`, `meta/stats.json`, `meta/tasks.parquet`,
//! `meta/episodes/chunk-*/file-*.parquet`, `data/chunk-*/file-*.parquet`.

mod committer;
mod encoder;
pub mod episode_writer;
pub mod info;
mod jpeg;
pub mod label;
pub mod merge;
mod meta_files;
mod parquet_io;
pub mod reader;
mod stats;
pub mod video;
pub mod writer;

pub use episode_writer::EpisodeWriter;
pub use info::{Feature, Info};
pub use merge::{MergeFilter, MergeReport, joint_spec, merge, merge_with};
pub use reader::{Dataset, EpisodeRow};
pub use writer::{ADVANTAGE, DatasetSpec, DatasetWriter, PRIVILEGED_OBJECT_POSES};

/// Names of the 14 joints as LeRobot's ALOHA features list them.
pub fn joint_names() -> Vec<String> {
    control::JOINT_NAMES.iter().map(|s| s.to_string()).collect()
}
