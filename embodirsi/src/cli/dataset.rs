//! `embodirsi dataset info|validate|merge|recover`.

use clap::Subcommand;
use std::path::PathBuf;

use anyhow::Result;

use super::emit;

#[derive(Subcommand, Debug)]
pub enum DatasetCmd {
    /// Prints a dataset's description: fps, features, episodes, frames, tasks (JSON).
    Info {
        /// Dataset root (the folder holding meta/ and data/).
        root: PathBuf,
    },
    /// Checks every committed episode: files readable, indices contiguous, timestamps
    /// exactly frame_index / fps. Exits 1 with the offending file named.
    Validate {
        /// Dataset root (the folder holding meta/ and data/).
        root: PathBuf,
    },
    /// Salvages an MCAP log cut short (a killed recorder): every message of every complete
    /// chunk goes into a new, finished file.
    Recover {
        /// The damaged MCAP file.
        #[arg(long)]
        mcap: PathBuf,
        /// Where to write the salvaged log.
        #[arg(long)]
        out: PathBuf,
    },
    /// Exports datasets for training a VLA with openpi or LeRobot: LeRobot v3.0, images
    /// resized with padding to 224 px, each frame's advantage label appended to its
    /// instruction as text (" Advantage: positive" / " Advantage: negative"), each
    /// episode once.
    Export {
        /// Source dataset (repeat for several: a round's demonstrations and rollouts).
        #[arg(long = "dataset", required = true)]
        datasets: Vec<PathBuf>,
        /// New dataset to write.
        #[arg(long)]
        out: PathBuf,
        /// Side of the square output images, px (openpi's ALOHA policies take 224).
        #[arg(long, default_value_t = 224)]
        image_size: usize,
        /// MP4 video (AV1, as LeRobot stores it; needs ffmpeg) instead of PNG images.
        #[arg(long)]
        video: bool,
        /// Keep the plain instructions (the advantage stays only as its column).
        #[arg(long)]
        no_text_condition: bool,
        /// Only episodes marked successful.
        #[arg(long)]
        successful_only: bool,
    },
    /// Merges datasets into a new one, each episode counted once (by its episode id), with
    /// optional filters, as rounds accumulate (paper eq. data_update).
    Merge {
        /// New dataset to write.
        #[arg(long)]
        out: PathBuf,
        /// Keep only successful episodes.
        #[arg(long)]
        successful_only: bool,
        /// At most this many episodes per task.
        #[arg(long)]
        max_per_task: Option<usize>,
        /// Input datasets, in order (the first sets fps and cameras).
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
    },
}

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
            let bar = batch::progress::bar(0, "merging", "episodes");
            let report = record::lerobot::merge_with(inputs, out, &filter, &mut |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })?;
            bar.finish_and_clear();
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
            let bar = batch::progress::bar(0, "validating", "data files");
            let frames = ds.validate_with(&mut |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })?;
            bar.finish_and_clear();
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
