//! A crash-safe LeRobot v3.0 dataset writer.
//!
//! Each episode goes to its own data file (v3.0 allows one or many episodes per file);
//! every file is written under a temporary name, synced and renamed into place, and
//! `meta/info.json` is renamed last. A reader trusts `info.json`'s `total_episodes`, so
//! an episode interrupted anywhere before that rename is simply absent, never half-visible.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_schema::{DataType, Field, Fields, Schema, SchemaRef};
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::json;

use super::committer::{CommitJob, Committer};
use super::encoder::EncoderPool;
use super::info::Info;
use super::joint_names;
use super::meta_files::EpisodeRecord;
use crate::durable::write_atomic;
use crate::error::{RecordError, Result};

/// What a new dataset holds.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetSpec {
    /// Frames per second (ALOHA: 50).
    pub fps: u32,
    /// Robot type (`aloha`).
    pub robot_type: String,
    /// Cameras: LeRobot name (`cam_high`), height and width in px.
    pub cameras: Vec<(String, usize, usize)>,
    /// Store camera streams as MP4 video (`dtype: video`, needs ffmpeg) instead of PNG
    /// images in the parquet files (`dtype: image`).
    pub video: bool,
    /// Carry the per-frame `advantage` label column (bool; frames without a label
    /// write false).
    pub advantage: bool,
    /// Carry, per frame, which frame of each camera it holds and how old that frame was
    /// at the frame's tick: [`CAMERA_FRAME_SEQ`] (int64 per camera) and
    /// [`CAMERA_FRAME_AGE_MS`] (float32 per camera, ms), from each image's
    /// [`crate::FrameTiming`] (cameras that run at their own rate, on the robot).
    pub camera_timing: bool,
    /// Objects whose poses each frame carries in the privileged, training-only
    /// [`PRIVILEGED_OBJECT_POSES`] column (twin datasets; empty: no such column, and
    /// frames' [`crate::RecordedFrame::privileged_object_poses`] are not stored).
    pub privileged_objects: Vec<String>,
}

/// Writes a LeRobot v3.0 dataset, one episode at a time: [`DatasetWriter::begin_episode`]
/// streams frames to disk as they come (PNG encoding on worker threads), or
/// [`DatasetWriter::write_episode`] writes a whole episode held in memory.
pub struct DatasetWriter {
    pub(crate) root: PathBuf,
    pub(crate) spec: DatasetSpec,
    pub(crate) info: Info,
    pub(crate) tasks: Vec<String>,
    /// Finished episodes per task (a task only an abandoned episode used is dropped again).
    task_uses: Vec<u64>,
    /// Index and first global frame index of the next episode.
    next: (u64, u64),
    pub(crate) committer: Committer,
    pub(crate) schema: SchemaRef,
    pub(crate) encoder: EncoderPool,
    /// Counts begun episodes, so that images of an abandoned one are told apart.
    pub(crate) generation: u64,
    /// ffmpeg encoder of video datasets.
    pub(crate) video_encoder: Option<&'static str>,
}

/// Per-frame scalar columns and their dtypes: LeRobot's, then ours.
const SCALAR_FEATURES: [(&str, &str); 7] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
    ("intervention", "bool"),
    ("control_source", "string"),
];

/// The advantage-label column of annotated datasets.
pub const ADVANTAGE: &str = "advantage";
/// Each camera's frame sequence number per row (datasets with camera timing).
pub const CAMERA_FRAME_SEQ: &str = "observation.camera_frame_seq";
/// Each camera's frame age at the row's tick, ms (datasets with camera timing).
pub const CAMERA_FRAME_AGE_MS: &str = "observation.camera_frame_age_ms";
/// The privileged, training-only object poses (float32, [`crate::OBJECT_POSE_LEN`] per
/// object, names `<object>.x` .. `<object>.qz`): outside `observation.*`, so that
/// LeRobot and openpi training, which take their inputs from `observation.*`, never
/// read them.
pub const PRIVILEGED_OBJECT_POSES: &str = "privileged.object_poses";
/// Names of one object's pose values in [`PRIVILEGED_OBJECT_POSES`], in order.
pub const POSE_VALUE_NAMES: [&str; crate::OBJECT_POSE_LEN] = ["x", "y", "z", "qw", "qx", "qy", "qz"];

pub(crate) const VECTOR_FEATURES: [&str; 4] =
    ["observation.state", "action", "observation.velocity", "observation.effort"];
pub(crate) const CHUNKS_SIZE: u64 = 1000;
const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";

/// Data-file properties: snappy for the numeric columns; PNG bytes are stored as they
/// are (compressing them again costs CPU and saves nothing), without dictionary or
/// min/max statistics.
pub(crate) fn data_properties(spec: &DatasetSpec) -> WriterProperties {
    let mut b = WriterProperties::builder().set_compression(Compression::SNAPPY);
    for (cam, _, _) in spec.cameras.iter().filter(|_| !spec.video) {
        let col = parquet::schema::types::ColumnPath::new(vec![format!("observation.images.{cam}"), "bytes".into()]);
        b = b
            .set_column_compression(col.clone(), Compression::UNCOMPRESSED)
            .set_column_dictionary_enabled(col.clone(), false)
            .set_column_statistics_enabled(col, parquet::file::properties::EnabledStatistics::None);
    }
    b.build()
}

pub(crate) fn vector_field(name: &str, dim: usize) -> Field {
    Field::new(
        name,
        DataType::FixedSizeList(Arc::new(Field::new("element", DataType::Float32, true)), dim as i32),
        true,
    )
}

pub(crate) fn image_fields() -> Fields {
    Fields::from(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)])
}

fn image_type() -> DataType {
    DataType::Struct(image_fields())
}

impl DatasetWriter {
    /// Creates an empty dataset at `root` (which must not hold one already).
    pub fn create(root: &Path, spec: DatasetSpec) -> Result<DatasetWriter> {
        if root.join("meta/info.json").exists() {
            return Err(RecordError::invalid(root.join("meta/info.json"), "a dataset exists here already"));
        }
        if spec.fps == 0 {
            return Err(RecordError::BadEpisode("fps must be > 0".into()));
        }
        for (i, name) in spec.privileged_objects.iter().enumerate() {
            // Readers take the objects back from the value names (`<object>.x`).
            if name.is_empty() || name.contains('.') || spec.privileged_objects[..i].contains(name) {
                return Err(RecordError::BadEpisode(format!(
                    "privileged object {name:?}: names must be non-empty, unique and without a `.`"
                )));
            }
        }
        for dir in ["meta/episodes/chunk-000", "data/chunk-000"] {
            std::fs::create_dir_all(root.join(dir)).map_err(|e| RecordError::io(root.join(dir), e))?;
        }
        let video = match spec.video {
            false => None,
            true => {
                if spec.cameras.iter().any(|(_, h, w)| h % 2 != 0 || w % 2 != 0) {
                    return Err(RecordError::BadEpisode("video needs even image sizes (yuv420p)".into()));
                }
                let w = spec.cameras.iter().map(|c| c.2).min().unwrap_or(64);
                let h = spec.cameras.iter().map(|c| c.1).min().unwrap_or(64);
                Some(super::video::encoder_for(w, h).ok_or_else(|| {
                    RecordError::BadEpisode(
                        "video datasets need ffmpeg with libsvtav1 or libx264 on the PATH (or record images instead)"
                            .into(),
                    )
                })?)
            }
        };
        let mut features = serde_json::Map::new();
        for name in VECTOR_FEATURES {
            features.insert(name.into(), json!({"dtype": "float32", "shape": [14], "names": joint_names()}));
        }
        for (cam, h, w) in &spec.cameras {
            let feature = match video {
                None => json!({"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]}),
                Some((_, codec)) => json!({
                    "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                    "info": {"video.height": h, "video.width": w, "video.codec": codec, "video.pix_fmt": "yuv420p",
                             "video.is_depth_map": false, "video.fps": spec.fps, "video.channels": 3, "has_audio": false}
                }),
            };
            features.insert(format!("observation.images.{cam}"), feature);
        }
        for (name, dtype) in SCALAR_FEATURES {
            features.insert(name.into(), json!({"dtype": dtype, "shape": [1], "names": null}));
        }
        if spec.advantage {
            features.insert(ADVANTAGE.into(), json!({"dtype": "bool", "shape": [1], "names": null}));
        }
        if spec.camera_timing {
            let names: Vec<&str> = spec.cameras.iter().map(|(c, _, _)| c.as_str()).collect();
            let n = names.len();
            features.insert(CAMERA_FRAME_SEQ.into(), json!({"dtype": "int64", "shape": [n], "names": names}));
            features.insert(CAMERA_FRAME_AGE_MS.into(), json!({"dtype": "float32", "shape": [n], "names": names}));
        }
        if !spec.privileged_objects.is_empty() {
            let names = privileged_names(&spec.privileged_objects);
            features.insert(
                PRIVILEGED_OBJECT_POSES.into(),
                json!({"dtype": "float32", "shape": [names.len()], "names": names}),
            );
        }
        let info = Info {
            codebase_version: "v3.0".into(),
            robot_type: Some(spec.robot_type.clone()),
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            chunks_size: CHUNKS_SIZE,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            fps: spec.fps,
            splits: BTreeMap::from([("train".to_string(), "0:0".to_string())]),
            data_path: "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet".into(),
            video_path: video.map(|_| VIDEO_PATH.to_string()),
            features,
        };
        let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        let encoder =
            EncoderPool::new(threads, 4 * threads.max(spec.cameras.len())).map_err(|e| RecordError::io(root, e))?;
        let schema = Arc::new(data_schema(&spec));
        let video_keys: Vec<String> = match video {
            Some(_) => spec.cameras.iter().map(|(c, _, _)| format!("observation.images.{c}")).collect(),
            None => Vec::new(),
        };
        let committer =
            Committer::start(root.into(), info.clone(), video_keys).map_err(|e| RecordError::io(root, e))?;
        let w = DatasetWriter {
            root: root.into(),
            spec,
            info,
            tasks: Vec::new(),
            task_uses: Vec::new(),
            next: (0, 0),
            committer,
            schema,
            encoder,
            generation: 0,
            video_encoder: video.map(|(encoder, _)| encoder),
        };
        w.write_info()?;
        Ok(w)
    }

    /// Index of `task`, adding it to the task table when new (see [`Self::forget_task`]).
    pub(crate) fn task_index(&mut self, task: &str) -> usize {
        match self.tasks.iter().position(|t| t == task) {
            Some(i) => i,
            None => {
                self.tasks.push(task.to_string());
                self.task_uses.push(0);
                self.tasks.len() - 1
            }
        }
    }

    /// Drops `task` again when an abandoned episode added it and no finished one uses it.
    pub(crate) fn forget_task(&mut self, task_index: usize) {
        if task_index + 1 == self.tasks.len() && self.task_uses[task_index] == 0 {
            self.tasks.pop();
            self.task_uses.pop();
        }
    }

    /// The next episode's index and first global frame index.
    pub(crate) fn next_episode(&self) -> (u64, u64) {
        self.next
    }

    /// Hands a finished episode (data file complete, not yet synced) to the commit thread.
    pub(crate) fn hand_over(
        &mut self,
        tmp: PathBuf,
        path: PathBuf,
        file: std::fs::File,
        record: EpisodeRecord,
        videos: Vec<(PathBuf, PathBuf)>,
    ) -> Result<u64> {
        let index = record.index;
        let used: Vec<usize> = std::iter::once(&record.task)
            .chain(&record.extra_tasks)
            .filter_map(|task| self.tasks.iter().position(|t| t == task))
            .collect();
        let next = (index + 1, record.from + record.length);
        self.committer.submit(CommitJob { tmp, path, file, record, tasks: self.tasks.clone(), videos })?;
        for t in used {
            self.task_uses[t] += 1;
        }
        self.next = next;
        Ok(index)
    }

    /// Waits until every finished episode is committed (durable and visible).
    pub fn flush(&self) -> Result<()> {
        self.committer.wait_for(self.next.0)
    }

    /// Threads encoding PNG images.
    pub fn encoder_threads(&self) -> usize {
        self.encoder.threads()
    }

    /// Episodes committed (durable and visible) so far.
    pub fn episodes(&self) -> u64 {
        self.committer.committed()
    }

    fn write_info(&self) -> Result<()> {
        let path = self.root.join("meta/info.json");
        let text = serde_json::to_string_pretty(&self.info).map_err(|e| RecordError::invalid(&path, e.to_string()))?;
        write_atomic(&path, text.as_bytes())
    }
}

/// The data files' Arrow schema, with the `huggingface` features metadata `datasets` reads.
fn data_schema(spec: &DatasetSpec) -> Schema {
    let mut fields: Vec<Field> = VECTOR_FEATURES.iter().map(|name| vector_field(name, 14)).collect();
    for (cam, _, _) in spec.cameras.iter().filter(|_| !spec.video) {
        fields.push(Field::new(format!("observation.images.{cam}"), image_type(), true));
    }
    fields.push(Field::new("timestamp", DataType::Float32, true));
    for name in ["frame_index", "episode_index", "index", "task_index"] {
        fields.push(Field::new(name, DataType::Int64, true));
    }
    fields.push(Field::new("intervention", DataType::Boolean, true));
    fields.push(Field::new("control_source", DataType::Utf8, true));
    if spec.advantage {
        fields.push(Field::new(ADVANTAGE, DataType::Boolean, true));
    }
    if spec.camera_timing {
        let n = spec.cameras.len() as i32;
        let list = |t: DataType| DataType::FixedSizeList(Arc::new(Field::new("element", t, true)), n);
        fields.push(Field::new(CAMERA_FRAME_SEQ, list(DataType::Int64), true));
        fields.push(Field::new(CAMERA_FRAME_AGE_MS, list(DataType::Float32), true));
    }
    if !spec.privileged_objects.is_empty() {
        fields.push(vector_field(PRIVILEGED_OBJECT_POSES, privileged_len(spec)));
    }
    Schema::new(fields)
        .with_metadata(std::collections::HashMap::from([("huggingface".to_string(), hf_features(spec).to_string())]))
}

fn hf_features(spec: &DatasetSpec) -> serde_json::Value {
    let mut f = serde_json::Map::new();
    for name in VECTOR_FEATURES {
        f.insert(
            name.into(),
            json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": 14, "_type": "List"}),
        );
    }
    for (cam, _, _) in &spec.cameras {
        f.insert(format!("observation.images.{cam}"), json!({"_type": "Image"}));
    }
    for (name, dtype) in SCALAR_FEATURES {
        f.insert(name.into(), json!({"dtype": dtype, "_type": "Value"}));
    }
    if spec.advantage {
        f.insert(ADVANTAGE.into(), json!({"dtype": "bool", "_type": "Value"}));
    }
    if spec.camera_timing {
        let n = spec.cameras.len();
        for (name, dtype) in [(CAMERA_FRAME_SEQ, "int64"), (CAMERA_FRAME_AGE_MS, "float32")] {
            f.insert(name.into(), json!({"feature": {"dtype": dtype, "_type": "Value"}, "length": n, "_type": "List"}));
        }
    }
    if !spec.privileged_objects.is_empty() {
        f.insert(
            PRIVILEGED_OBJECT_POSES.into(),
            json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": privileged_len(spec), "_type": "List"}),
        );
    }
    json!({"info": {"features": f}})
}

/// Values per frame in the [`PRIVILEGED_OBJECT_POSES`] column of `spec`.
pub(crate) fn privileged_len(spec: &DatasetSpec) -> usize {
    spec.privileged_objects.len() * crate::OBJECT_POSE_LEN
}

/// The [`PRIVILEGED_OBJECT_POSES`] feature's value names: `<object>.x` .. `<object>.qz`.
pub(crate) fn privileged_names(objects: &[String]) -> Vec<String> {
    objects.iter().flat_map(|o| POSE_VALUE_NAMES.iter().map(move |v| format!("{o}.{v}"))).collect()
}
