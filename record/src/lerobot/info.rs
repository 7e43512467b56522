//! `meta/info.json`: the dataset's description.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// One feature (column) of the dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// `float32`, `int64`, `bool`, `string`, `image` or `video`.
    pub dtype: String,
    /// Shape of one value (`[14]`, `[480, 640, 3]`, `[1]`).
    pub shape: Vec<usize>,
    /// Names of the entries, when named.
    pub names: Option<serde_json::Value>,
}

/// The contents of `meta/info.json` (LeRobot v3.0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// Always `v3.0`.
    pub codebase_version: String,
    /// Robot type (`aloha`).
    pub robot_type: Option<String>,
    /// Committed episodes.
    pub total_episodes: u64,
    /// Committed frames.
    pub total_frames: u64,
    /// Distinct tasks.
    pub total_tasks: u64,
    /// Files per chunk folder.
    pub chunks_size: u64,
    /// Target data file size, MB.
    pub data_files_size_in_mb: u64,
    /// Target video file size, MB.
    pub video_files_size_in_mb: u64,
    /// Frames per second.
    pub fps: u32,
    /// Splits (`train: "0:N"`).
    pub splits: BTreeMap<String, String>,
    /// Data file template.
    pub data_path: String,
    /// Video file template (null without video features).
    pub video_path: Option<String>,
    /// Features by name.
    pub features: serde_json::Map<String, serde_json::Value>,
}

impl Info {
    /// The feature `name`, parsed.
    pub fn feature(&self, name: &str) -> Option<Feature> {
        self.features.get(name).and_then(|v| serde_json::from_value(v.clone()).ok())
    }

    /// Video file of camera feature `key` (`observation.images.cam_high`) at a chunk and
    /// file index, when the dataset has videos.
    pub fn video_file(&self, key: &str, chunk: u64, file: u64) -> Option<String> {
        self.video_path.as_ref().map(|p| {
            p.replace("{video_key}", key)
                .replace("{chunk_index:03d}", &format!("{chunk:03}"))
                .replace("{file_index:03d}", &format!("{file:03}"))
        })
    }

    /// Data file of an episode's chunk and file index.
    pub fn data_file(&self, chunk: u64, file: u64) -> String {
        self.data_path
            .replace("{chunk_index:03d}", &format!("{chunk:03}"))
            .replace("{file_index:03d}", &format!("{file:03}"))
    }
}
