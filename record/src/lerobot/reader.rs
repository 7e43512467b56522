//! Reading and validating LeRobot v3.0 datasets (ours and those LeRobot writes).

use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int64Type};
use arrow_array::{Array, RecordBatch};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::info::Info;
use crate::episode::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};
use crate::error::{RecordError, Result};

fn string_column(batch: &RecordBatch, name: &str) -> Option<Vec<String>> {
    let col = batch.column_by_name(name)?;
    let a = col.as_string_opt::<i32>()?;
    Some(a.iter().map(|v| v.unwrap_or_default().to_string()).collect())
}

fn data_source(name: &str) -> DataSource {
    match name {
        "rollout" => DataSource::Rollout,
        "rollout_with_correction" => DataSource::RolloutWithCorrection,
        "hil" => DataSource::Hil,
        "evaluation" => DataSource::Evaluation,
        _ => DataSource::Demo,
    }
}

/// Tolerance of the timestamp check, s (LeRobot's `tolerance_s`).
pub const TIMESTAMP_TOLERANCE_S: f64 = 1e-4;

/// One episode's row of `meta/episodes`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeRow {
    /// Episode index.
    pub index: u64,
    /// Tasks (instructions).
    pub tasks: Vec<String>,
    /// Frames.
    pub length: u64,
    /// Data file chunk.
    pub chunk: u64,
    /// Data file index.
    pub file: u64,
    /// First global frame index.
    pub from: u64,
    /// One past the last global frame index.
    pub to: u64,
    /// Our per-episode columns, where the dataset has them (LeRobot's own do not: then the
    /// identity is the dataset folder and index, the source `demo`, the rest empty).
    pub meta: EpisodeMeta,
    /// Where each video camera's frames of this episode are (video datasets only).
    pub videos: Vec<VideoSpan>,
}

/// An episode's span of one camera's video file.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoSpan {
    /// Feature key (`observation.images.cam_high`).
    pub key: String,
    /// Video chunk index.
    pub chunk: u64,
    /// Video file index.
    pub file: u64,
    /// First frame's time in the file, s.
    pub from_s: f64,
    /// End of the episode in the file, s.
    pub to_s: f64,
}

/// One video key's columns of an episodes batch: key, chunk, file, from, to.
type VideoColumns = (String, Vec<i64>, Vec<i64>, Vec<f64>, Vec<f64>);

/// An opened dataset.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// Root folder.
    pub root: PathBuf,
    /// `meta/info.json`.
    pub info: Info,
    /// Committed episodes (the first `info.total_episodes` rows of `meta/episodes`).
    pub episodes: Vec<EpisodeRow>,
}

/// Every record batch of a parquet file. The parquet crate (60.2) panics on some corrupt
/// column data instead of erroring (found by fuzzing): a panic while reading is this
/// file's error, not the process's end.
fn read_parquet(path: &Path) -> Result<Vec<RecordBatch>> {
    let file = std::fs::File::open(path).map_err(|e| RecordError::io(path, e))?;
    let read = std::panic::catch_unwind(move || {
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .and_then(|b| b.build())
            .map_err(|e| format!("not a readable parquet file: {e}"))?;
        reader.collect::<std::result::Result<Vec<_>, _>>().map_err(|e| format!("corrupt parquet data: {e}"))
    });
    match read {
        Ok(batches) => batches.map_err(|m| RecordError::invalid(path, m)),
        Err(_) => Err(RecordError::invalid(path, "corrupt parquet data (the parquet reader gave up on it)")),
    }
}

fn i64_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<i64>> {
    let col = batch.column_by_name(name).ok_or_else(|| RecordError::invalid(path, format!("no column `{name}`")))?;
    let a = col
        .as_primitive_opt::<Int64Type>()
        .ok_or_else(|| RecordError::invalid(path, format!("column `{name}` is not int64")))?;
    Ok(a.iter().map(|v| v.unwrap_or(-1)).collect())
}

/// Reads and checks `meta/info.json`: a v3.0 dataset with a frame rate and the index
/// features every frame has.
fn read_info(root: &Path) -> Result<Info> {
    let info_path = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info_path).map_err(|e| RecordError::io(&info_path, e))?;
    let info: Info = serde_json::from_str(&text)
        .map_err(|e| RecordError::invalid(&info_path, format!("not a LeRobot info.json: {e}")))?;
    if info.codebase_version != "v3.0" {
        return Err(RecordError::invalid(
            &info_path,
            format!("codebase_version `{}`, expected `v3.0`", info.codebase_version),
        ));
    }
    if info.fps == 0 {
        return Err(RecordError::invalid(&info_path, "fps must be > 0"));
    }
    for required in ["timestamp", "frame_index", "episode_index", "index", "task_index"] {
        if !info.features.contains_key(required) {
            return Err(RecordError::invalid(&info_path, format!("features lack `{required}`")));
        }
    }
    // The file templates name files inside the dataset, never outside it.
    for (field, template) in [("data_path", Some(&info.data_path)), ("video_path", info.video_path.as_ref())] {
        let Some(t) = template else { continue };
        let p = Path::new(t.as_str());
        if p.is_absolute() || p.components().any(|c| !matches!(c, std::path::Component::Normal(_))) {
            return Err(RecordError::invalid(
                &info_path,
                format!("{field} = {t:?}: expected a path inside the dataset (relative, no `..`)"),
            ));
        }
    }
    Ok(info)
}

/// Most frames an episode may claim (about 15 days at 50 Hz): a length read from a file
/// sizes allocations, so a larger one is refused rather than believed.
pub const MAX_EPISODE_FRAMES: u64 = 64 << 20;
/// Largest image side the reader decodes, px (the writer's own limit).
pub const MAX_IMAGE_SIDE: u32 = 4096;

/// `v` as an index, count or offset: non-negative, or an error naming `what`.
fn non_negative(v: i64, what: &str, path: &Path) -> Result<u64> {
    u64::try_from(v).map_err(|_| RecordError::invalid(path, format!("{what} = {v}: expected 0 or more")))
}

/// The video columns of an episodes table, one per video feature: the chunk, the file
/// and the span in it of every row.
fn video_columns(batch: &RecordBatch, info: &Info, path: &Path) -> Result<Vec<VideoColumns>> {
    let f64s = |name: &str| {
        batch.column_by_name(name).and_then(|c| c.as_primitive_opt::<Float64Type>().map(|a| a.values().to_vec()))
    };
    let mut spans: Vec<VideoColumns> = Vec::new();
    for (key, f) in &info.features {
        if f.get("dtype").and_then(|d| d.as_str()) != Some("video") {
            continue;
        }
        let col = |p: &str| format!("videos/{key}/{p}");
        let chunk = i64_column(batch, &col("chunk_index"), path)?;
        let file = i64_column(batch, &col("file_index"), path)?;
        let from = f64s(&col("from_timestamp"))
            .ok_or_else(|| RecordError::invalid(path, format!("no float64 column `{}`", col("from_timestamp"))))?;
        let to = f64s(&col("to_timestamp"))
            .ok_or_else(|| RecordError::invalid(path, format!("no float64 column `{}`", col("to_timestamp"))))?;
        spans.push((key.clone(), chunk, file, from, to));
    }
    Ok(spans)
}

/// The rows of one record batch of an episodes table (`path`) as episodes of the
/// dataset at `root`; our own columns (ids, sources, resets, events) where they exist.
fn episode_rows(batch: &RecordBatch, info: &Info, root: &Path, path: &Path) -> Result<Vec<EpisodeRow>> {
    let idx = i64_column(batch, "episode_index", path)?;
    let len = i64_column(batch, "length", path)?;
    let chunk = i64_column(batch, "data/chunk_index", path)?;
    let file = i64_column(batch, "data/file_index", path)?;
    let from = i64_column(batch, "dataset_from_index", path)?;
    let to = i64_column(batch, "dataset_to_index", path)?;
    let tasks_col = batch.column_by_name("tasks").ok_or_else(|| RecordError::invalid(path, "no column `tasks`"))?;
    let tasks =
        tasks_col.as_list_opt::<i32>().ok_or_else(|| RecordError::invalid(path, "column `tasks` is not a list"))?;
    let ids = string_column(batch, "episode_id");
    let sources = string_column(batch, "data_source");
    let configs = string_column(batch, "config_id");
    let scenes = string_column(batch, "scene");
    let resets = string_column(batch, "reset");
    let event_lists = string_column(batch, "events");
    let rounds = i64_column(batch, "round", path).ok();
    let seeds = i64_column(batch, "seed", path).ok();
    let success = batch.column_by_name("success").and_then(|c| c.as_boolean_opt().cloned());
    let spans = video_columns(batch, info, path)?;
    let mut rows = Vec::with_capacity(batch.num_rows());
    for r in 0..batch.num_rows() {
        let t = tasks.value(r);
        let names: Vec<String> = match t.as_string_opt::<i32>() {
            Some(s) => s.iter().flatten().map(str::to_string).collect(),
            None => {
                t.as_string_opt::<i64>().map(|s| s.iter().flatten().map(str::to_string).collect()).unwrap_or_default()
            }
        };
        let pick = |v: &Option<Vec<String>>| v.as_ref().map(|v| v[r].clone()).unwrap_or_default();
        let meta = EpisodeMeta {
            task: names.first().cloned().unwrap_or_default(),
            scene: pick(&scenes),
            config_id: pick(&configs),
            seed: seeds.as_ref().map_or(0, |v| v[r] as u64),
            round: rounds.as_ref().map_or(0, |v| v[r] as u32),
            data_source: data_source(&pick(&sources)),
            success: success.as_ref().and_then(|b| if b.is_null(r) { None } else { Some(b.value(r)) }),
            episode_id: ids.as_ref().map(|v| v[r].clone()).unwrap_or_else(|| format!("{}#{}", root.display(), idx[r])),
            reset: resets.as_ref().and_then(|v| serde_json::from_str(&v[r]).ok()).unwrap_or_default(),
            events: event_lists.as_ref().and_then(|v| serde_json::from_str(&v[r]).ok()).unwrap_or_default(),
        };
        let at = |v: &[i64], what: &str| non_negative(v[r], &format!("row {r}: {what}"), path);
        let (from_i, to_i, length) =
            (at(&from, "dataset_from_index")?, at(&to, "dataset_to_index")?, at(&len, "length")?);
        if length > MAX_EPISODE_FRAMES || to_i.checked_sub(from_i) != Some(length) {
            return Err(RecordError::invalid(
                path,
                format!("row {r}: length {length} for frames {from_i}..{to_i} (at most {MAX_EPISODE_FRAMES})"),
            ));
        }
        let mut videos = Vec::with_capacity(spans.len());
        for (key, c, f, a, b) in &spans {
            let (from_s, to_s) = (a[r], b[r]);
            if !(from_s.is_finite() && to_s.is_finite() && 0.0 <= from_s && from_s <= to_s) {
                return Err(RecordError::invalid(path, format!("row {r}: {key} spans {from_s}..{to_s} s")));
            }
            videos.push(VideoSpan {
                key: key.clone(),
                chunk: at(c, &format!("{key} chunk_index"))?,
                file: at(f, &format!("{key} file_index"))?,
                from_s,
                to_s,
            });
        }
        rows.push(EpisodeRow {
            meta,
            index: at(&idx, "episode_index")?,
            tasks: names,
            length,
            chunk: at(&chunk, "data/chunk_index")?,
            file: at(&file, "data/file_index")?,
            from: from_i,
            to: to_i,
            videos,
        });
    }
    Ok(rows)
}

impl Dataset {
    /// Opens a dataset: reads `meta/info.json` and `meta/episodes`, with errors naming the file.
    pub fn open(root: &Path) -> Result<Dataset> {
        let info = read_info(root)?;
        let mut episodes = Vec::new();
        if info.total_episodes > 0 {
            let dir = root.join("meta/episodes");
            let mut files: Vec<PathBuf> = walk_parquet(&dir)?;
            files.sort();
            for path in files {
                for batch in read_parquet(&path)? {
                    episodes.extend(episode_rows(&batch, &info, root, &path)?);
                }
            }
            episodes.sort_by_key(|e| e.index);
            // Only committed episodes count: a row beyond total_episodes is an interrupted write.
            episodes.truncate(info.total_episodes as usize);
            if (episodes.len() as u64) < info.total_episodes {
                return Err(RecordError::invalid(
                    &dir,
                    format!("{} episode rows for total_episodes = {}", episodes.len(), info.total_episodes),
                ));
            }
        }
        Ok(Dataset { root: root.into(), info, episodes })
    }

    /// Checks every committed episode's frames: the data file reads, frame indices run
    /// 0..length, global indices match the episode table, and timestamps equal
    /// frame_index / fps within [`TIMESTAMP_TOLERANCE_S`]. Returns the frames checked.
    pub fn validate(&self) -> Result<u64> {
        self.validate_with(&mut |_, _| {})
    }

    /// [`Dataset::validate`], telling `progress(done, total)` after each data file.
    pub fn validate_with(&self, progress: &mut dyn FnMut(usize, usize)) -> Result<u64> {
        let fps = self.info.fps as f64;
        let mut checked = 0;
        let mut files: Vec<(u64, u64)> = self.episodes.iter().map(|e| (e.chunk, e.file)).collect();
        files.sort();
        files.dedup();
        // By index: a row's episode is found in O(1), not by a scan per row.
        let by_index: std::collections::HashMap<i64, &EpisodeRow> =
            self.episodes.iter().map(|e| (e.index as i64, e)).collect();
        let total = files.len();
        for (done, (chunk, file)) in files.into_iter().enumerate() {
            progress(done, total);
            let path = self.root.join(self.info.data_file(chunk, file));
            for batch in read_parquet(&path)? {
                let ep = i64_column(&batch, "episode_index", &path)?;
                let frame = i64_column(&batch, "frame_index", &path)?;
                let index = i64_column(&batch, "index", &path)?;
                let ts_col = batch
                    .column_by_name("timestamp")
                    .ok_or_else(|| RecordError::invalid(&path, "no column `timestamp`"))?;
                let ts: Vec<f64> = match ts_col.as_primitive_opt::<Float32Type>() {
                    Some(a) => a.iter().map(|v| v.map_or(f64::NAN, |x| x as f64)).collect(),
                    None => return Err(RecordError::invalid(&path, "column `timestamp` is not float32")),
                };
                for r in 0..batch.num_rows() {
                    let Some(e) = by_index.get(&ep[r]) else { continue };
                    if frame[r] < 0 || frame[r] as u64 >= e.length {
                        return Err(RecordError::invalid(
                            &path,
                            format!("episode {}: frame_index {} outside 0..{}", e.index, frame[r], e.length),
                        ));
                    }
                    if index[r] as u64 != e.from + frame[r] as u64 {
                        return Err(RecordError::invalid(
                            &path,
                            format!(
                                "episode {}: index {} where {} was expected",
                                e.index,
                                index[r],
                                e.from + frame[r] as u64
                            ),
                        ));
                    }
                    let expected = frame[r] as f64 / fps;
                    let off = (ts[r] - expected).abs();
                    if off.is_nan() || off > TIMESTAMP_TOLERANCE_S {
                        return Err(RecordError::invalid(
                            &path,
                            format!(
                                "episode {} frame {}: timestamp {} s, expected {expected} s (a gap or a wrong fps)",
                                e.index, frame[r], ts[r]
                            ),
                        ));
                    }
                    checked += 1;
                }
            }
        }
        progress(total, total);
        // Videos hold every episode's frames.
        let mut counted: std::collections::BTreeMap<String, u64> = std::collections::BTreeMap::new();
        for e in &self.episodes {
            for span in &e.videos {
                let rel = self.info.video_file(&span.key, span.chunk, span.file).unwrap_or_default();
                let path = self.root.join(&rel);
                if !path.exists() {
                    return Err(RecordError::invalid(&path, format!("episode {}: video file missing", e.index)));
                }
                let frames = match counted.get(&rel) {
                    Some(n) => *n,
                    None => {
                        let n = super::video::frame_count(&path)?;
                        counted.insert(rel.clone(), n);
                        n
                    }
                };
                let needed = (span.to_s * fps).round() as u64;
                if frames < needed {
                    return Err(RecordError::invalid(
                        &path,
                        format!("{frames} frames, episode {} needs {needed} (truncated video?)", e.index),
                    ));
                }
            }
        }
        let expected: u64 = self.episodes.iter().map(|e| e.length).sum();
        if checked != expected {
            return Err(RecordError::invalid(
                self.root.join("data"),
                format!("{checked} frames found for {expected} in meta/episodes"),
            ));
        }
        // What the reader relies on besides the indices: every vector's width and every
        // stored image, decoded (one corrupt PNG in a late frame passed a check of the
        // first frames and then failed training; found by fuzzing). A video's frames are
        // counted above and its first frame decoded here.
        let every_image = !self.has_video();
        for e in &self.episodes {
            self.read_episode_where(e.index, &|k| every_image || k == 0)?;
        }
        Ok(checked)
    }
}

impl Dataset {
    /// Image features (`observation.images.<name>`): name, height, width, in info order.
    pub fn cameras(&self) -> Vec<(String, usize, usize)> {
        self.info
            .features
            .keys()
            .filter_map(|k| {
                let f = self.info.feature(k)?;
                let cam = k.strip_prefix("observation.images.")?;
                let camera = (f.dtype == "image" || f.dtype == "video") && f.shape.len() == 3;
                camera.then(|| (cam.to_string(), f.shape[0], f.shape[1]))
            })
            .collect()
    }

    /// The objects whose poses the privileged, training-only
    /// [`super::PRIVILEGED_OBJECT_POSES`] column holds, in order (empty when the dataset
    /// has no such column), from the feature's value names (`<object>.x` .. `.qz`).
    pub fn privileged_objects(&self) -> Result<Vec<String>> {
        use super::writer::{POSE_VALUE_NAMES, PRIVILEGED_OBJECT_POSES};
        let Some(value) = self.info.features.get(PRIVILEGED_OBJECT_POSES) else { return Ok(Vec::new()) };
        let bad = |why: &str| {
            RecordError::invalid(self.root.join("meta/info.json"), format!("{PRIVILEGED_OBJECT_POSES}: {why}"))
        };
        let names: Vec<&str> = value
            .get("names")
            .and_then(|n| n.as_array())
            .ok_or_else(|| bad("no list of value names"))?
            .iter()
            .map(|n| n.as_str().ok_or_else(|| bad("a value name is not a string")))
            .collect::<Result<_>>()?;
        if names.is_empty() || !names.len().is_multiple_of(crate::OBJECT_POSE_LEN) {
            return Err(bad(&format!("{} value names, not {} per object", names.len(), crate::OBJECT_POSE_LEN)));
        }
        let mut objects = Vec::with_capacity(names.len() / crate::OBJECT_POSE_LEN);
        for group in names.chunks_exact(crate::OBJECT_POSE_LEN) {
            let object =
                group[0].strip_suffix(".x").ok_or_else(|| bad(&format!("{:?} should end in `.x`", group[0])))?;
            for (name, value) in group.iter().zip(POSE_VALUE_NAMES) {
                if name.strip_prefix(object).and_then(|r| r.strip_prefix('.')) != Some(value) {
                    return Err(bad(&format!("{name:?} should be `{object}.{value}`")));
                }
            }
            objects.push(object.to_string());
        }
        Ok(objects)
    }

    /// True when the cameras are stored as MP4 video.
    pub fn has_video(&self) -> bool {
        self.info.features.values().any(|f| f.get("dtype").and_then(|d| d.as_str()) == Some("video"))
    }

    /// The decoded frames of episode `e`'s camera `cam` from its video (the episode's span).
    fn video_frames(&self, e: &EpisodeRow, cam: &str, h: usize, w: usize) -> Result<Vec<Vec<u8>>> {
        let key = format!("observation.images.{cam}");
        let span = e.videos.iter().find(|v| v.key == key).ok_or_else(|| {
            RecordError::invalid(
                self.root.join("meta/episodes"),
                format!("episode {}: no video span for {key}", e.index),
            )
        })?;
        let rel = self.info.video_file(&key, span.chunk, span.file).unwrap_or_default();
        let path = self.root.join(rel);
        let all = super::video::decode(&path, w, h)?;
        let first = (span.from_s * self.info.fps as f64).round() as usize;
        let n = e.length as usize;
        if all.len() < first + n {
            return Err(RecordError::invalid(
                &path,
                format!("{} frames, episode {} needs {}..{}", all.len(), e.index, first, first + n),
            ));
        }
        Ok(all[first..first + n].to_vec())
    }

    /// `meta/tasks.parquet`: the task strings by task index.
    pub fn task_table(&self) -> Result<Vec<String>> {
        let path = self.root.join("meta/tasks.parquet");
        let mut table: Vec<(i64, String)> = Vec::new();
        for batch in read_parquet(&path)? {
            let index = i64_column(&batch, "task_index", &path)?;
            let names = batch
                .columns()
                .iter()
                .zip(batch.schema().fields())
                .find(|(_, f)| f.name() != "task_index")
                .map(|(c, _)| c.clone())
                .ok_or_else(|| RecordError::invalid(&path, "no task column"))?;
            let strings: Vec<String> = if let Some(a) = names.as_string_opt::<i64>() {
                a.iter().map(|s| s.unwrap_or_default().to_string()).collect()
            } else if let Some(a) = names.as_string_opt::<i32>() {
                a.iter().map(|s| s.unwrap_or_default().to_string()).collect()
            } else {
                return Err(RecordError::invalid(&path, "the task column is not text"));
            };
            table.extend(index.iter().copied().zip(strings));
        }
        table.sort_by_key(|(i, _)| *i);
        Ok(table.into_iter().map(|(_, t)| t).collect())
    }

    /// The task of every frame of episode `index` (its `task_index` column through the
    /// task table), in frame order.
    pub fn frame_tasks(&self, index: u64) -> Result<Vec<String>> {
        let e = self.episodes.iter().find(|e| e.index == index).ok_or_else(|| {
            RecordError::invalid(self.root.join("meta/episodes"), format!("no committed episode {index}"))
        })?;
        let table = self.task_table()?;
        let path = self.root.join(self.info.data_file(e.chunk, e.file));
        let mut out = Vec::with_capacity(e.length.min(1 << 16) as usize);
        for batch in read_parquet(&path)? {
            let (ep, task) = (i64_column(&batch, "episode_index", &path)?, i64_column(&batch, "task_index", &path)?);
            for (e_i, t) in ep.iter().zip(task.iter()) {
                if *e_i as u64 == index {
                    let name = table.get(*t as usize).ok_or_else(|| {
                        RecordError::invalid(&path, format!("task_index {t} is not in meta/tasks.parquet"))
                    })?;
                    out.push(name.clone());
                }
            }
        }
        Ok(out)
    }

    /// All frames of committed episode `index`, images decoded to RGB. Columns LeRobot's
    /// datasets lack (velocity, intervention, control_source) read as zeros / false / policy.
    pub fn read_episode(&self, index: u64) -> Result<Vec<RecordedFrame>> {
        self.read_episode_where(index, &|_| true)
    }

    /// All frames of committed episode `index`, as [`Dataset::read_episode`], but with
    /// images only on the frames (0-based within the episode) that `with_images` keeps;
    /// the others carry none. Decoding PNG frames is most of a read, and a learner that
    /// samples every 4th frame needs every frame's state and action but a quarter of
    /// the images.
    pub fn read_episode_where(&self, index: u64, with_images: &dyn Fn(usize) -> bool) -> Result<Vec<RecordedFrame>> {
        let e = self.episodes.iter().find(|e| e.index == index).ok_or_else(|| {
            RecordError::invalid(self.root.join("meta/episodes"), format!("no committed episode {index}"))
        })?;
        let path = self.root.join(self.info.data_file(e.chunk, e.file));
        let cameras = self.cameras();
        let video = self.has_video();
        let mut decoded: Vec<Vec<Vec<u8>>> = Vec::new();
        if video {
            for (cam, h, w) in &cameras {
                decoded.push(self.video_frames(e, cam, *h, *w)?);
            }
        }
        let privileged = self.privileged_objects()?.len() * crate::OBJECT_POSE_LEN;
        let mut frames = Vec::with_capacity(e.length.min(1 << 16) as usize);
        for batch in read_parquet(&path)? {
            let ep = i64_column(&batch, "episode_index", &path)?;
            let vec14 = |name: &str| -> Result<Option<Vec<f32>>> {
                let Some(col) = batch.column_by_name(name) else { return Ok(None) };
                let list = col
                    .as_fixed_size_list_opt()
                    .ok_or_else(|| RecordError::invalid(&path, format!("`{name}` is not a fixed-size list")))?;
                if list.value_length() != 14 {
                    let n = list.value_length();
                    return Err(RecordError::invalid(
                        &path,
                        format!("`{name}` holds {n} values per frame, expected 14"),
                    ));
                }
                let values = list
                    .values()
                    .as_primitive_opt::<Float32Type>()
                    .ok_or_else(|| RecordError::invalid(&path, format!("`{name}` is not float32")))?;
                Ok(Some(values.values().to_vec()))
            };
            let (state, action) = (vec14("observation.state")?, vec14("action")?);
            let (velocity, effort) = (vec14("observation.velocity")?, vec14("observation.effort")?);
            let intervention = batch.column_by_name("intervention").and_then(|c| c.as_boolean_opt().cloned());
            let advantage = batch.column_by_name("advantage").and_then(|c| c.as_boolean_opt().cloned());
            let sources = string_column(&batch, "control_source");
            let timing = camera_timing(&batch, cameras.len(), &path)?;
            let poses = privileged_poses(&batch, privileged, &path)?;
            let mut images = Vec::new();
            for (cam, _, _) in cameras.iter().filter(|_| !video) {
                let col = batch
                    .column_by_name(&format!("observation.images.{cam}"))
                    .ok_or_else(|| RecordError::invalid(&path, format!("no column for camera {cam}")))?;
                let st = col
                    .as_struct_opt()
                    .ok_or_else(|| RecordError::invalid(&path, format!("camera {cam} is not an image struct")))?;
                let bytes = st
                    .column_by_name("bytes")
                    .and_then(|b| b.as_binary_opt::<i32>().cloned())
                    .ok_or_else(|| RecordError::invalid(&path, format!("camera {cam} has no bytes")))?;
                images.push(bytes);
            }
            let row = |v: &Option<Vec<f32>>, r: usize| -> [f32; 14] {
                let mut out = [0.0; 14];
                if let Some(v) = v {
                    out.copy_from_slice(&v[14 * r..14 * r + 14]);
                }
                out
            };
            for r in 0..batch.num_rows() {
                if ep[r] as u64 != index {
                    continue;
                }
                let k = frames.len();
                let keep = with_images(k);
                let mut imgs = Vec::with_capacity(if keep { cameras.len() } else { 0 });
                for (b, (_, h, w)) in images.iter().zip(&cameras).filter(|_| keep) {
                    imgs.push(decode_image(b.value(r), (*w, *h), &path)?);
                }
                for (c, (_, h, w)) in cameras.iter().enumerate().filter(|_| video && keep) {
                    imgs.push(CameraImage::from_rgb(*w, *h, std::mem::take(&mut decoded[c][k])));
                }
                if let Some((seq, age)) = &timing {
                    let n = cameras.len();
                    for (c, img) in imgs.iter_mut().enumerate() {
                        let (s, a) = (seq[r * n + c], age[r * n + c]);
                        img.timing = (s >= 0).then_some(crate::FrameTiming { seq: s as u64, age_ms: a });
                    }
                }
                let source = match sources.as_ref().map(|s| s[r].as_str()) {
                    Some("hold") => control::Source::Hold,
                    Some("recovery") => control::Source::Recovery,
                    Some("operator") => control::Source::Operator,
                    Some("stopped") => control::Source::Stopped,
                    _ => control::Source::Policy,
                };
                frames.push(RecordedFrame {
                    state: row(&state, r),
                    velocity: row(&velocity, r),
                    effort: row(&effort, r),
                    action: row(&action, r),
                    source,
                    intervention: intervention.as_ref().is_some_and(|b| b.value(r)),
                    recovery: source == control::Source::Recovery,
                    limited: false,
                    advantage: advantage.as_ref().map(|b| b.value(r)),
                    images: imgs,
                    privileged_object_poses: poses
                        .as_ref()
                        .map_or_else(Vec::new, |p| p[r * privileged..(r + 1) * privileged].to_vec()),
                });
            }
        }
        if frames.len() as u64 != e.length {
            return Err(RecordError::invalid(
                &path,
                format!("episode {index}: {} frames for length {}", frames.len(), e.length),
            ));
        }
        Ok(frames)
    }
}

/// The privileged object poses of a batch, flat (`per_row` values a row), where the
/// dataset declares them (`per_row` > 0); the column must then be there, float32, that wide.
fn privileged_poses(batch: &RecordBatch, per_row: usize, path: &Path) -> Result<Option<Vec<f32>>> {
    use super::writer::PRIVILEGED_OBJECT_POSES;
    if per_row == 0 {
        return Ok(None);
    }
    let bad = || {
        RecordError::invalid(path, format!("`{PRIVILEGED_OBJECT_POSES}`: expected {per_row} float32 values per frame"))
    };
    let list = batch
        .column_by_name(PRIVILEGED_OBJECT_POSES)
        .and_then(|c| c.as_fixed_size_list_opt())
        .filter(|l| l.value_length() as usize == per_row)
        .ok_or_else(bad)?;
    let values = list.values().as_primitive_opt::<Float32Type>().ok_or_else(bad)?.values().to_vec();
    if values.len() != batch.num_rows() * per_row {
        return Err(bad());
    }
    Ok(Some(values))
}

/// The camera-timing columns of a batch, flat (row-major, one value per camera), where
/// the dataset has them; checked against the camera count.
fn camera_timing(batch: &RecordBatch, cameras: usize, path: &Path) -> Result<Option<(Vec<i64>, Vec<f32>)>> {
    use super::writer::{CAMERA_FRAME_AGE_MS, CAMERA_FRAME_SEQ};
    let (Some(seq), Some(age)) = (batch.column_by_name(CAMERA_FRAME_SEQ), batch.column_by_name(CAMERA_FRAME_AGE_MS))
    else {
        return Ok(None);
    };
    let bad = |name: &str| RecordError::invalid(path, format!("`{name}`: expected {cameras} values per frame"));
    let seq = seq
        .as_fixed_size_list_opt()
        .filter(|l| l.value_length() as usize == cameras)
        .ok_or_else(|| bad(CAMERA_FRAME_SEQ))?;
    let age = age
        .as_fixed_size_list_opt()
        .filter(|l| l.value_length() as usize == cameras)
        .ok_or_else(|| bad(CAMERA_FRAME_AGE_MS))?;
    let seq = seq.values().as_primitive_opt::<Int64Type>().ok_or_else(|| bad(CAMERA_FRAME_SEQ))?.values().to_vec();
    let age = age.values().as_primitive_opt::<Float32Type>().ok_or_else(|| bad(CAMERA_FRAME_AGE_MS))?.values().to_vec();
    if seq.len() != batch.num_rows() * cameras || age.len() != seq.len() {
        return Err(bad(CAMERA_FRAME_SEQ));
    }
    Ok(Some((seq, age)))
}

/// Decodes a stored image (PNG, or a camera's JPEG) that the camera's feature says is
/// `(width, height)`, checking the header's size before allocating the pixels; `path`
/// names the file in errors.
pub fn decode_image(bytes: &[u8], (width, height): (usize, usize), path: &Path) -> Result<CameraImage> {
    if super::jpeg::is_jpeg(bytes) {
        return super::jpeg::decode(bytes, width, height)
            .map_err(|e| RecordError::invalid(path, format!("image: {e}")));
    }
    decode_png(bytes, (width, height), path)
}

/// Decodes an 8-bit RGB PNG that the camera's feature says is `(width, height)`; the
/// header's size is checked before anything is allocated for the pixels.
fn decode_png(bytes: &[u8], (width, height): (usize, usize), path: &Path) -> Result<CameraImage> {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().map_err(|e| RecordError::invalid(path, format!("image: {e}")))?;
    let (w, h) = (reader.info().width, reader.info().height);
    if w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE || (w as usize, h as usize) != (width, height) {
        return Err(RecordError::invalid(
            path,
            format!("image: {w}x{h} px, the feature says {width}x{height} (at most {MAX_IMAGE_SIDE} a side)"),
        ));
    }
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info = reader.next_frame(&mut buf).map_err(|e| RecordError::invalid(path, format!("image: {e}")))?;
    if info.color_type != png::ColorType::Rgb || info.bit_depth != png::BitDepth::Eight {
        return Err(RecordError::invalid(
            path,
            format!("image: {:?} {:?}, expected 8-bit RGB", info.color_type, info.bit_depth),
        ));
    }
    buf.truncate(info.buffer_size());
    Ok(CameraImage::from_rgb(info.width as usize, info.height as usize, buf))
}

fn walk_parquet(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|e| RecordError::io(dir, e))?;
    for entry in entries {
        let path = entry.map_err(|e| RecordError::io(dir, e))?.path();
        if path.is_dir() {
            out.extend(walk_parquet(&path)?);
        } else if path.extension().is_some_and(|x| x == "parquet") {
            out.push(path);
        }
    }
    Ok(out)
}
