//! `embodirsi dataset export`: a LeRobot v3.0 dataset for training a VLA (pi0 / pi0.5)
//! with openpi or LeRobot on a GPU, from our datasets (a round's demonstrations and
//! retained rollouts, annotated or not).
//!
//! - The advantage condition travels as text, as RECAP does for external VLAs: each
//!   frame's task is its instruction with ` Advantage: positive` or ` Advantage: negative`
//!   appended from its `advantage` label (frames without one keep the plain instruction),
//!   so a frame's `task_index` can change within an episode; the `advantage` column is
//!   kept beside it. At test time the prompt carries ` Advantage: positive`.
//! - Images are resized with padding to `image_size` (224: what openpi's ALOHA
//!   policies take; `resize_with_pad`, bilinear), camera names and features as ALOHA's.
//! - Several inputs merge into one output, each episode once (by `episode_id`).

use std::collections::BTreeSet;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use fast_image_resize::images::Image;
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};
use record::CameraImage;
use record::lerobot::{Dataset, DatasetSpec, DatasetWriter};
use serde::Serialize;

/// What to export.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Source datasets, in order.
    pub datasets: Vec<PathBuf>,
    /// The dataset to write (must not exist).
    pub out: PathBuf,
    /// Side of the square output images, px.
    pub image_size: usize,
    /// MP4 video instead of PNG images (needs ffmpeg).
    pub video: bool,
    /// Append the advantage text to the instruction of labelled frames.
    pub text_condition: bool,
    /// Only episodes marked successful.
    pub successful_only: bool,
}

/// What the export wrote.
#[derive(Clone, Debug, Serialize)]
pub struct ExportReport {
    /// Output folder.
    pub out: String,
    /// Episodes written.
    pub episodes: usize,
    /// Frames written.
    pub frames: usize,
    /// Episodes skipped as already written (same `episode_id`).
    pub duplicates: usize,
    /// Episodes skipped as not successful.
    pub unsuccessful: usize,
    /// Frames labelled positive / negative / unlabelled.
    pub positive_frames: usize,
    /// See `positive_frames`.
    pub negative_frames: usize,
    /// See `positive_frames`.
    pub unlabelled_frames: usize,
}

/// The instruction a VLA sees for a frame with label `z`.
pub fn conditioned(instruction: &str, z: Option<bool>) -> String {
    match z {
        Some(true) => format!("{instruction} Advantage: positive"),
        Some(false) => format!("{instruction} Advantage: negative"),
        None => instruction.to_string(),
    }
}

/// `image` scaled to fit `size` x `size` keeping its aspect ratio, centred on black (as
/// openpi's `resize_with_pad`).
pub fn resize_with_pad(image: &CameraImage, size: usize, resizer: &mut Resizer) -> Result<CameraImage> {
    let scale = size as f64 / image.width.max(image.height) as f64;
    let (w, h) = (
        ((image.width as f64 * scale).round() as usize).clamp(1, size),
        ((image.height as f64 * scale).round() as usize).clamp(1, size),
    );
    let src = Image::from_vec_u8(image.width as u32, image.height as u32, image.rgb.clone(), PixelType::U8x3)
        .context("a camera image of the wrong size")?;
    let mut dst = Image::new(w as u32, h as u32, PixelType::U8x3);
    let options = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Bilinear));
    resizer.resize(&src, &mut dst, &options).context("resizing")?;
    let scaled = dst.into_vec();
    let mut rgb = vec![0u8; size * size * 3];
    let (x0, y0) = ((size - w) / 2, (size - h) / 2);
    for y in 0..h {
        let row = &scaled[y * w * 3..(y + 1) * w * 3];
        let at = ((y0 + y) * size + x0) * 3;
        rgb[at..at + w * 3].copy_from_slice(row);
    }
    Ok(CameraImage::from_rgb(size, size, rgb))
}

/// Runs the export (see the module docs).
pub fn export(options: &ExportOptions) -> Result<ExportReport> {
    if options.datasets.is_empty() {
        bail!("give at least one --dataset");
    }
    if !(16..=1024).contains(&options.image_size) {
        bail!("--image-size: {} is invalid, expected 16..=1024 px", options.image_size);
    }
    let sources: Vec<Dataset> = options
        .datasets
        .iter()
        .map(|d| Dataset::open(d).with_context(|| format!("--dataset {}", d.display())))
        .collect::<Result<_>>()?;
    let cameras: Vec<String> = sources[0].cameras().into_iter().map(|c| c.0).collect();
    for (d, ds) in options.datasets.iter().zip(&sources) {
        let have: Vec<String> = ds.cameras().into_iter().map(|c| c.0).collect();
        if have != cameras {
            bail!("--dataset {} has cameras {have:?}, the first has {cameras:?}", d.display());
        }
    }
    let labelled = sources.iter().any(|d| d.info.feature(record::lerobot::ADVANTAGE).is_some());
    let spec = DatasetSpec {
        fps: sources[0].info.fps,
        robot_type: sources[0].info.robot_type.clone().unwrap_or_else(|| "aloha".into()),
        cameras: cameras.iter().map(|c| (c.clone(), options.image_size, options.image_size)).collect(),
        video: options.video,
        advantage: labelled,
        camera_timing: false,
        // Privileged labels are for our learner's training only: never exported.
        privileged_objects: Vec::new(),
    };
    let mut writer =
        DatasetWriter::create(&options.out, spec).with_context(|| format!("--out {}", options.out.display()))?;
    let total: usize = sources.iter().map(|d| d.episodes.len()).sum();
    let bar = batch::progress::bar(total as u64, "exporting", "episodes");
    let mut resizer = Resizer::new();
    let mut seen = BTreeSet::new();
    let mut report = ExportReport {
        out: options.out.display().to_string(),
        episodes: 0,
        frames: 0,
        duplicates: 0,
        unsuccessful: 0,
        positive_frames: 0,
        negative_frames: 0,
        unlabelled_frames: 0,
    };
    for ds in &sources {
        for e in &ds.episodes {
            bar.inc(1);
            if !seen.insert(e.meta.episode_id.clone()) {
                report.duplicates += 1;
                continue;
            }
            if options.successful_only && e.meta.success != Some(true) {
                report.unsuccessful += 1;
                continue;
            }
            let frames = ds.read_episode(e.index)?;
            let Some(first) = frames.first() else { continue };
            let instruction = e.meta.task.clone();
            let task_of = |z: Option<bool>| {
                if options.text_condition { conditioned(&instruction, z) } else { instruction.clone() }
            };
            let mut meta = e.meta.clone();
            meta.task = task_of(first.advantage);
            let mut episode = writer.begin_episode(&meta.task)?;
            for mut f in frames {
                match f.advantage {
                    Some(true) => report.positive_frames += 1,
                    Some(false) => report.negative_frames += 1,
                    None => report.unlabelled_frames += 1,
                }
                f.images = f
                    .images
                    .iter()
                    .map(|img| resize_with_pad(img, options.image_size, &mut resizer))
                    .collect::<Result<_>>()?;
                let task = task_of(f.advantage);
                episode.push_with_task(f, &task)?;
                report.frames += 1;
            }
            episode.finish(&meta)?;
            report.episodes += 1;
        }
    }
    writer.flush()?;
    bar.finish_and_clear();
    Ok(report)
}
