//! `embodirsi dataset info|validate|merge|recover`.

use anyhow::Result;

use super::emit;
use crate::DatasetCmd;

pub fn dataset(which: &DatasetCmd) -> Result<bool> {
    match which {
        DatasetCmd::Export { datasets, out, image_size, video, no_text_condition, successful_only } => {
            let report = learner::export::export(&learner::export::ExportOptions {
                datasets: datasets.clone(),
                out: out.clone(),
                image_size: *image_size,
                video: *video,
                text_condition: !no_text_condition,
                successful_only: *successful_only,
            })?;
            emit(&format!(
                "{} episodes, {} frames into {} ({} positive, {} negative, {} unlabelled frames; {} duplicates, {} unsuccessful skipped)",
                report.episodes,
                report.frames,
                report.out,
                report.positive_frames,
                report.negative_frames,
                report.unlabelled_frames,
                report.duplicates,
                report.unsuccessful
            ));
            emit(&serde_json::to_string(&report)?);
            Ok(true)
        }
        DatasetCmd::Info { root } => {
            let ds = record::lerobot::Dataset::open(root)?;
            let tasks: std::collections::BTreeSet<&String> = ds.episodes.iter().flat_map(|e| &e.tasks).collect();
            emit(&serde_json::to_string(&serde_json::json!({
                "root": root, "codebase_version": ds.info.codebase_version, "fps": ds.info.fps,
                "robot_type": ds.info.robot_type, "episodes": ds.info.total_episodes, "frames": ds.info.total_frames,
                "tasks": tasks, "features": ds.info.features.keys().collect::<Vec<_>>(),
            }))?);
            Ok(true)
        }
        DatasetCmd::Merge { out, successful_only, max_per_task, inputs } => {
            let filter =
                record::lerobot::MergeFilter { successful_only: *successful_only, max_per_task: *max_per_task };
            let report = record::lerobot::merge(inputs, out, &filter)?;
            emit(&format!(
                "{}: {} episodes written of {} read ({} duplicates, {} filtered)",
                out.display(),
                report.episodes_written,
                report.episodes_read,
                report.duplicates,
                report.filtered
            ));
            emit(&serde_json::to_string(&report)?);
            Ok(true)
        }
        DatasetCmd::Recover { mcap, out } => {
            let r = record::mcap_log::recover(mcap, out)?;
            emit(&format!(
                "{}: {} messages salvaged into {}{}",
                mcap.display(),
                r.messages,
                out.display(),
                if r.input_complete { " (the input was complete)" } else { "" }
            ));
            emit(&serde_json::to_string(&r)?);
            Ok(true)
        }
        DatasetCmd::Validate { root } => {
            let ds = record::lerobot::Dataset::open(root)?;
            let frames = ds.validate()?;
            emit(&format!(
                "{}: valid LeRobot v3.0 dataset, {} episodes, {frames} frames at {} fps",
                root.display(),
                ds.info.total_episodes,
                ds.info.fps
            ));
            Ok(true)
        }
    }
}
