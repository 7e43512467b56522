//! Reading and validating LeRobot v3.0 datasets (ours and those LeRobot writes).

use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Int64Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::info::Info;
use crate::error::{RecordError, Result};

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
}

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

fn read_parquet(path: &Path) -> Result<Vec<RecordBatch>> {
    let file = std::fs::File::open(path).map_err(|e| RecordError::io(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| RecordError::invalid(path, format!("not a readable parquet file: {e}")))?;
    reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| RecordError::invalid(path, format!("corrupt parquet data: {e}")))
}

fn i64_column(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<i64>> {
    let col = batch.column_by_name(name).ok_or_else(|| RecordError::invalid(path, format!("no column `{name}`")))?;
    let a = col
        .as_primitive_opt::<Int64Type>()
        .ok_or_else(|| RecordError::invalid(path, format!("column `{name}` is not int64")))?;
    Ok(a.iter().map(|v| v.unwrap_or(-1)).collect())
}

impl Dataset {
    /// Opens a dataset: reads `meta/info.json` and `meta/episodes`, with errors naming the file.
    pub fn open(root: &Path) -> Result<Dataset> {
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
        let mut episodes = Vec::new();
        if info.total_episodes > 0 {
            let dir = root.join("meta/episodes");
            let mut files: Vec<PathBuf> = walk_parquet(&dir)?;
            files.sort();
            for path in files {
                for batch in read_parquet(&path)? {
                    let idx = i64_column(&batch, "episode_index", &path)?;
                    let len = i64_column(&batch, "length", &path)?;
                    let chunk = i64_column(&batch, "data/chunk_index", &path)?;
                    let file = i64_column(&batch, "data/file_index", &path)?;
                    let from = i64_column(&batch, "dataset_from_index", &path)?;
                    let to = i64_column(&batch, "dataset_to_index", &path)?;
                    let tasks_col = batch
                        .column_by_name("tasks")
                        .ok_or_else(|| RecordError::invalid(&path, "no column `tasks`"))?;
                    let tasks = tasks_col
                        .as_list_opt::<i32>()
                        .ok_or_else(|| RecordError::invalid(&path, "column `tasks` is not a list"))?;
                    for r in 0..batch.num_rows() {
                        let t = tasks.value(r);
                        let names: Vec<String> = match t.as_string_opt::<i32>() {
                            Some(s) => s.iter().flatten().map(str::to_string).collect(),
                            None => t
                                .as_string_opt::<i64>()
                                .map(|s| s.iter().flatten().map(str::to_string).collect())
                                .unwrap_or_default(),
                        };
                        episodes.push(EpisodeRow {
                            index: idx[r] as u64,
                            tasks: names,
                            length: len[r] as u64,
                            chunk: chunk[r] as u64,
                            file: file[r] as u64,
                            from: from[r] as u64,
                            to: to[r] as u64,
                        });
                    }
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
        let fps = self.info.fps as f64;
        let mut checked = 0;
        let mut files: Vec<(u64, u64)> = self.episodes.iter().map(|e| (e.chunk, e.file)).collect();
        files.sort();
        files.dedup();
        let mut seen_frames = 0u64;
        for (chunk, file) in files {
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
                    let Some(e) = self.episodes.iter().find(|e| e.index as i64 == ep[r]) else { continue };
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
                seen_frames += batch.num_rows() as u64;
            }
        }
        let expected: u64 = self.episodes.iter().map(|e| e.length).sum();
        if checked != expected {
            return Err(RecordError::invalid(
                self.root.join("data"),
                format!("{checked} frames found for {expected} in meta/episodes"),
            ));
        }
        let _ = seen_frames;
        Ok(checked)
    }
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
