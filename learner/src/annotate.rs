//! `embodirsi annotate`: advantage labels from a value model (eq. td_advantage),
//! written into a copy of the dataset as its `advantage` column.
//!
//! For every frame t of every episode, V(o_t, l) comes from the value checkpoint;
//! A_t = R_t + V(o_{t+n}, l) - V(o_t, l) with R = 0 and n = 50 by default (clamped at
//! the episode's end); per task, delta is a quantile of that task's advantages (or a
//! fixed value) and z_t = 1[A_t > delta]; then, in corrected or taken-over episodes,
//! the intervention's frames are positive and the policy's stretch right before it
//! negative (`mark_interventions`). The source dataset is never modified.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use record::lerobot::Dataset;
use serde::Serialize;

use super::advantage::{Threshold, labels, mark_interventions, td_advantages, thresholds};
use super::checkpoint::ModelKind;
use super::model::{Model, SampleInput};
use super::samples::downsample_chw;

/// What to annotate.
#[derive(Clone, Debug)]
pub struct AnnotateOptions {
    /// Source dataset.
    pub dataset: PathBuf,
    /// Value checkpoint (`embodirsi train --value`).
    pub value: PathBuf,
    /// Annotated copy to write (must not exist).
    pub out: PathBuf,
    /// Lookahead n, steps.
    pub lookahead: usize,
    /// delta per task.
    pub threshold: Threshold,
    /// Corrections and operator takeovers positive, the policy's frames right before
    /// them negative ([`mark_interventions`]); `false`: the value model's labels alone.
    pub interventions: bool,
}

/// Per-task outcome.
#[derive(Clone, Debug, Serialize)]
pub struct TaskLabels {
    /// Instruction.
    pub task: String,
    /// Frames labelled.
    pub frames: usize,
    /// delta used.
    pub delta: f64,
    /// Share of frames with z = 1.
    pub positive_fraction: f64,
}

/// What an annotation run did.
#[derive(Clone, Debug, Serialize)]
pub struct AnnotateReport {
    /// Annotated dataset.
    pub out: String,
    /// Episodes written.
    pub episodes: usize,
    /// Per task.
    pub tasks: Vec<TaskLabels>,
}

/// Frames valued per forward pass. The first layer's unfolded input is about 280 KB a
/// frame (three cameras at 48 px); at 256 frames its 71 MB buffer was above the heap's
/// mmap threshold (`batch::malloc_tuning`, 32 MiB), so every batch was mapped and its pages
/// faulted in and cleared again, a fifth of annotate's time under `perf`. At 64 it stays in
/// the heap.
const VALUE_BATCH: usize = 64;

/// Values of every frame of one episode.
fn episode_values(model: &Model, frames: &[record::RecordedFrame], cameras: &[usize], task: usize) -> Result<Vec<f64>> {
    let s = model.config.shape.image_size;
    let per = 3 * s * s;
    let mut images = vec![0u8; frames.len() * per * cameras.len()];
    for (t, f) in frames.iter().enumerate() {
        for (k, &ci) in cameras.iter().enumerate() {
            let Some(img) = f.images.get(ci) else { bail!("frame {t} lacks camera {ci}") };
            let at = (t * cameras.len() + k) * per;
            downsample_chw(&img.rgb, img.height, img.width, s, &mut images[at..at + per]);
        }
    }
    let len = per * cameras.len();
    let mut values = Vec::with_capacity(frames.len());
    for start in (0..frames.len()).step_by(VALUE_BATCH) {
        let inputs: Vec<SampleInput<'_>> = (start..(start + VALUE_BATCH).min(frames.len()))
            .map(|t| SampleInput {
                images: &images[t * len..(t + 1) * len],
                state: &frames[t].state,
                task,
                advantage: true,
                time_s: t as f32 / model.config.fps as f32,
            })
            .collect();
        values.extend(model.values(&inputs)?.into_iter().map(f64::from));
    }
    Ok(values)
}

/// Annotates a copy of the dataset.
pub fn annotate(options: &AnnotateOptions) -> Result<AnnotateReport> {
    let model = Model::load(&options.value).with_context(|| format!("--value {}", options.value.display()))?;
    if model.config.kind != ModelKind::Value {
        bail!("--value {}: a policy checkpoint, not a value model (train one with --value)", options.value.display());
    }
    let ds = Dataset::open(&options.dataset).with_context(|| format!("--dataset {}", options.dataset.display()))?;
    let cams = ds.cameras();
    let mut camera_index = Vec::new();
    for want in &model.config.cameras {
        let Some(i) = cams.iter().position(|(c, _, _)| c == want) else {
            bail!("--dataset {} has no camera `{want}`, which the value model reads", options.dataset.display());
        };
        camera_index.push(i);
    }
    // Pass 1: advantages of every episode, pooled per task for the thresholds. Episodes
    // are read and valued on every core (decoding and unfolding the images, not the
    // network, take most of the time); the results keep the dataset's order.
    let bar = batch::progress::bar(ds.episodes.len() as u64, "values", "episodes");
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let valued = batch::map_in_order(
        ds.episodes.len(),
        threads,
        "value",
        || Ok(()),
        |_, i| {
            let e = &ds.episodes[i];
            let task = e.tasks.first().cloned().unwrap_or_default();
            let Some(t) = model.task_index(&task) else {
                bail!("episode {} has task {task:?}, which the value model was not trained on", e.index);
            };
            let frames = ds.read_episode(e.index)?;
            let a = td_advantages(&episode_values(&model, &frames, &camera_index, t)?, options.lookahead, None);
            bar.inc(1);
            Ok((a, frames.iter().map(|f| f.source).collect::<Vec<control::Source>>()))
        },
    )?;
    bar.finish_and_clear();
    let (advantages, sources): (Vec<Vec<f64>>, Vec<Vec<control::Source>>) = valued.into_iter().unzip();
    let mut by_task: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (e, a) in ds.episodes.iter().zip(&advantages) {
        by_task.entry(e.tasks.first().cloned().unwrap_or_default()).or_default().extend(a);
    }
    let deltas = thresholds(&by_task, options.threshold).map_err(|e| anyhow::anyhow!("threshold: {e}"))?;
    // Pass 2: the labels into a copy of the dataset, at the file level (no image is
    // decoded or encoded again).
    let mut positives: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    let mut all = Vec::with_capacity(ds.episodes.len());
    for ((e, a), src) in ds.episodes.iter().zip(&advantages).zip(&sources) {
        let task = e.tasks.first().cloned().unwrap_or_default();
        let mut z = labels(a, deltas[&task]);
        if options.interventions {
            mark_interventions(&mut z, src);
        }
        let counts = positives.entry(task).or_default();
        counts.0 += z.len();
        counts.1 += z.iter().filter(|v| **v).count();
        all.push(z);
    }
    record::lerobot::label::copy_with_advantage(&ds, &all, &options.out)
        .with_context(|| format!("--out {}", options.out.display()))?;
    Ok(AnnotateReport {
        out: options.out.display().to_string(),
        episodes: ds.episodes.len(),
        tasks: positives
            .into_iter()
            .map(|(task, (n, p))| TaskLabels {
                delta: deltas[&task],
                frames: n,
                positive_fraction: p as f64 / n.max(1) as f64,
                task,
            })
            .collect(),
    })
}
