//! Accumulating datasets across rounds (paper eq. data_update): each saved episode is
//! counted once (by its stable `episode_id`), with per-task budgets and filters.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::reader::Dataset;
use super::writer::{DatasetSpec, DatasetWriter};
use crate::error::{RecordError, Result};

/// Which episodes to take.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MergeFilter {
    /// Only episodes whose outcome is a success (as the paper trains).
    pub successful_only: bool,
    /// At most this many episodes per task (the paper's budgets: 50 / 200 / 400).
    pub max_per_task: Option<usize>,
}

/// What a merge did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MergeReport {
    /// Episodes found in the inputs.
    pub episodes_read: u64,
    /// Episodes written.
    pub episodes_written: u64,
    /// Episodes skipped because an earlier input already had them.
    pub duplicates: u64,
    /// Episodes skipped by the filter or the budget.
    pub filtered: u64,
    /// Episodes written per task.
    pub per_task: BTreeMap<String, usize>,
}

/// Merges `inputs` (in order) into a new dataset at `out`.
pub fn merge(inputs: &[PathBuf], out: &Path, filter: &MergeFilter) -> Result<MergeReport> {
    merge_with(inputs, out, filter, &mut |_, _| {})
}

/// The spec of a dataset that holds episodes of every one of `datasets`: the first's fps,
/// cameras and storage; the advantage, camera-timing and privileged columns where every
/// one has them. Datasets of other fps or cameras are an error naming the file.
pub fn joint_spec(datasets: &[Dataset]) -> Result<DatasetSpec> {
    let Some(first) = datasets.first() else {
        return Err(RecordError::invalid("(none)", "no input datasets"));
    };
    let spec = DatasetSpec {
        fps: first.info.fps,
        robot_type: first.info.robot_type.clone().unwrap_or_else(|| "aloha".into()),
        cameras: first.cameras(),
        // Merged datasets keep the first input's storage, where ffmpeg allows it.
        video: first.has_video() && super::video::available_encoder().is_some(),
        // Labels survive a merge only where every input has them.
        advantage: datasets.iter().all(|d| d.info.feature(super::writer::ADVANTAGE).is_some()),
        camera_timing: datasets.iter().all(|d| d.info.feature(super::writer::CAMERA_FRAME_SEQ).is_some()),
        // The privileged poses too: only where every input has the same objects.
        privileged_objects: {
            let objects: Vec<Vec<String>> = datasets.iter().map(Dataset::privileged_objects).collect::<Result<_>>()?;
            if objects.iter().all(|o| *o == objects[0]) { objects[0].clone() } else { Vec::new() }
        },
    };
    for d in &datasets[1..] {
        if d.info.fps != spec.fps || d.cameras() != spec.cameras {
            return Err(RecordError::invalid(
                d.root.join("meta/info.json"),
                format!(
                    "fps {} and cameras {:?} differ from {}'s ({} fps, {:?})",
                    d.info.fps,
                    d.cameras(),
                    first.root.display(),
                    spec.fps,
                    spec.cameras
                ),
            ));
        }
    }
    Ok(spec)
}

/// [`merge`], telling `progress(read, total)` after each input episode.
pub fn merge_with(
    inputs: &[PathBuf],
    out: &Path,
    filter: &MergeFilter,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<MergeReport> {
    let datasets: Vec<Dataset> = inputs.iter().map(|p| Dataset::open(p)).collect::<Result<_>>()?;
    if datasets.is_empty() {
        return Err(RecordError::invalid(out, "no input datasets"));
    }
    let spec = joint_spec(&datasets)?;
    let mut writer = DatasetWriter::create(out, spec)?;
    let mut seen = HashSet::new();
    let mut report =
        MergeReport { episodes_read: 0, episodes_written: 0, duplicates: 0, filtered: 0, per_task: BTreeMap::new() };
    let total: usize = datasets.iter().map(|d| d.episodes.len()).sum();
    for d in &datasets {
        for e in &d.episodes {
            progress(report.episodes_read as usize, total);
            report.episodes_read += 1;
            if !seen.insert(e.meta.episode_id.clone()) {
                report.duplicates += 1;
                continue;
            }
            let count = report.per_task.get(&e.meta.task).copied().unwrap_or(0);
            let over_budget = filter.max_per_task.is_some_and(|m| count >= m);
            if (filter.successful_only && e.meta.success != Some(true)) || over_budget {
                report.filtered += 1;
                continue;
            }
            let frames = d.read_episode(e.index)?;
            writer.write_episode(&e.meta, &frames)?;
            report.episodes_written += 1;
            *report.per_task.entry(e.meta.task.clone()).or_insert(0) += 1;
        }
    }
    progress(total, total);
    Ok(report)
}
