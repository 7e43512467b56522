//! Training samples from a LeRobot dataset: at every `stride`-th frame of every
//! successful episode, the camera images (box-filtered to `image_size`), the joint
//! state, the time since the episode started, the task and the advantage label, with
//! the next `horizon` actions as the target (the last action repeated past the end:
//! the robot holds where the demonstration stopped).

use std::path::Path;

use anyhow::{Context, Result, bail};
use control::joint::GRIPPERS;
use record::OBJECT_POSE_LEN;
use record::lerobot::Dataset;

use super::checkpoint::ROBOT_DOF;
use super::objects::{OBJECT_LABELS, ObjectLabel, TaskObjectResolver, TaskObjects, frame_label};

/// How samples are cut from episodes.
#[derive(Clone, Debug)]
pub struct SampleOptions {
    /// Side of the square images, px.
    pub image_size: usize,
    /// Cameras, stacked along the channels in this order.
    pub cameras: Vec<String>,
    /// Action steps per target chunk.
    pub horizon: usize,
    /// A sample every `stride` frames.
    pub stride: usize,
    /// Worker threads for decoding.
    pub threads: usize,
    /// Keep only the first this many successful episodes of each task (a budget),
    /// counted across every dataset [`load`] is given the same [`PerTaskCount`] for.
    pub per_task: Option<usize>,
    /// Keep failed episodes too (value models learn from them; policies never do).
    pub include_failures: bool,
    /// Steps to success that map to value -1 (value targets, RECAP).
    pub value_horizon: usize,
    /// Also label every frame with every task's objects ([`Samples::task_labels`]), not
    /// only with its own episode's.
    pub every_task_labels: bool,
}

/// Samples in flat arrays (one allocation per field, not one per sample).
#[derive(Clone, Debug, Default)]
pub struct Samples {
    /// Bytes per sample: `3 * cameras * size * size`, CHW.
    pub image_len: usize,
    /// Images, u8 CHW per sample.
    pub images: Vec<u8>,
    /// Joint states, 14 per sample (rad; grippers 0..1).
    pub states: Vec<f32>,
    /// Seconds since the episode started.
    pub times: Vec<f32>,
    /// Index into [`Samples::tasks`].
    pub task: Vec<u16>,
    /// Advantage label z (demonstrations and unlabelled data: positive).
    pub advantage: Vec<bool>,
    /// Target chunks, `horizon * 14` per sample.
    pub actions: Vec<f32>,
    /// Value targets: -(steps to the episode's successful end) / value_horizon, clamped
    /// at -1; -1 throughout a failed episode.
    pub values: Vec<f32>,
    /// Training-only object labels ([`OBJECT_LABELS`] per sample, table frame; see
    /// [`crate::objects`]), from the dataset's privileged poses; zeros where it has none.
    pub object_labels: Vec<f32>,
    /// Weight of each label value in the object loss ([`OBJECT_LABELS`] per sample): 0
    /// for samples without labels (robot and LeRobot data) and for round objects' yaw.
    pub label_weights: Vec<f32>,
    /// With [`SampleOptions::every_task_labels`]: every task's object label at each
    /// sample, `tasks.len() * OBJECT_LABELS` per sample in task order (the sample's own
    /// task's row equals [`Samples::object_labels`]); empty otherwise. In a frame of one
    /// task's demonstration the other tasks' objects lie where their resets put them,
    /// whatever the arm does, so these rows teach the object head to place an object
    /// from its own image and not from a hand that, in its own task, ends on it.
    pub task_labels: Vec<f32>,
    /// The weights of [`Samples::task_labels`], as [`Samples::label_weights`] are of theirs
    /// (0 where the frame's scene lacks that task or its objects).
    pub task_label_weights: Vec<f32>,
    /// Instructions, index = task id.
    pub tasks: Vec<String>,
    /// Episodes the samples come from.
    pub episodes: usize,
    /// Frames those episodes hold.
    pub frames: usize,
}

impl Samples {
    /// Samples held.
    pub fn len(&self) -> usize {
        self.task.len()
    }

    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.task.is_empty()
    }

    /// Appends `other`'s samples (same image size and tasks).
    pub fn append(&mut self, other: Samples) {
        self.image_len = self.image_len.max(other.image_len);
        self.images.extend(other.images);
        self.states.extend(other.states);
        self.times.extend(other.times);
        self.task.extend(other.task);
        self.advantage.extend(other.advantage);
        self.actions.extend(other.actions);
        self.values.extend(other.values);
        self.object_labels.extend(other.object_labels);
        self.label_weights.extend(other.label_weights);
        self.task_labels.extend(other.task_labels);
        self.task_label_weights.extend(other.task_label_weights);
        self.episodes += other.episodes;
        self.frames += other.frames;
    }

    /// Makes every arm joint of every target chunk relative to its sample's joint state
    /// (rad), leaving the grippers absolute: the targets of a delta-action policy.
    pub fn make_actions_relative(&mut self) {
        let per_sample = self.actions.len().checked_div(self.states.len() / ROBOT_DOF).unwrap_or(0);
        if per_sample == 0 {
            return;
        }
        for (chunk, state) in self.actions.chunks_exact_mut(per_sample).zip(self.states.chunks_exact(ROBOT_DOF)) {
            for (k, v) in chunk.iter_mut().enumerate() {
                let d = k % ROBOT_DOF;
                if !GRIPPERS.contains(&d) {
                    *v -= state[d];
                }
            }
        }
    }
}

/// Box-filters an RGB image (HWC) to `size` x `size` and writes it CHW into `out`.
pub fn downsample_chw(rgb: &[u8], height: usize, width: usize, size: usize, out: &mut [u8]) {
    if size > 0 && height.is_multiple_of(size) && width.is_multiple_of(size) && rgb.len() >= height * width * 3 {
        return downsample_by_whole_blocks(rgb, width, height / size, width / size, size, out);
    }
    for oy in 0..size {
        let (y0, y1) = (oy * height / size, ((oy + 1) * height / size).max(oy * height / size + 1));
        for ox in 0..size {
            let (x0, x1) = (ox * width / size, ((ox + 1) * width / size).max(ox * width / size + 1));
            let mut sum = [0u32; 3];
            for y in y0..y1.min(height) {
                for x in x0..x1.min(width) {
                    let p = (y * width + x) * 3;
                    for c in 0..3 {
                        sum[c] += u32::from(rgb[p + c]);
                    }
                }
            }
            let n = ((y1.min(height) - y0) * (x1.min(width) - x0)).max(1) as u32;
            for c in 0..3 {
                out[c * size * size + oy * size + ox] = ((sum[c] + n / 2) / n) as u8;
            }
        }
    }
}

/// [`downsample_chw`] where every output pixel is a whole `fy` x `fx` block (96 px
/// cameras to the network's 48, every frame a learner reads or a policy sees): the same
/// sums and rounding, without the general case's per-pixel bounds.
fn downsample_by_whole_blocks(rgb: &[u8], width: usize, fy: usize, fx: usize, size: usize, out: &mut [u8]) {
    let n = (fy * fx) as u32;
    let plane = size * size;
    for oy in 0..size {
        for ox in 0..size {
            let mut sum = [0u32; 3];
            for y in oy * fy..(oy + 1) * fy {
                let start = (y * width + ox * fx) * 3;
                for px in rgb[start..start + fx * 3].chunks_exact(3) {
                    sum[0] += u32::from(px[0]);
                    sum[1] += u32::from(px[1]);
                    sum[2] += u32::from(px[2]);
                }
            }
            for c in 0..3 {
                out[c * plane + oy * size + ox] = ((sum[c] + n / 2) / n) as u8;
            }
        }
    }
}

/// Reads every successful episode of `root` into samples. `tasks`: the instruction
/// vocabulary to keep (a fine-tuned checkpoint's); `None` takes the dataset's, sorted.
/// An episode whose task is not in a given vocabulary is an error.
/// Episodes kept so far per task, carried from one dataset to the next so that
/// [`SampleOptions::per_task`] is a budget over all of a training run's datasets (rounds
/// accumulate: the first datasets given are the first to fill it).
pub type PerTaskCount = std::collections::BTreeMap<String, usize>;

/// Reads the samples of one dataset; `kept` holds the episodes per task already taken
/// from the datasets before it (start with an empty one) and is advanced.
pub fn load(
    root: &Path,
    options: &SampleOptions,
    tasks: Option<&[String]>,
    kept: &mut PerTaskCount,
) -> Result<Samples> {
    let dataset = Dataset::open(root).with_context(|| format!("dataset {}", root.display()))?;
    let privileged = dataset.privileged_objects()?;
    let cameras = dataset.cameras();
    let mut camera_index = Vec::new();
    for want in &options.cameras {
        let Some(i) = cameras.iter().position(|(c, _, _)| c == want) else {
            bail!(
                "dataset {} has no camera `{want}` (it has: {})",
                root.display(),
                cameras.iter().map(|c| c.0.as_str()).collect::<Vec<_>>().join(", ")
            );
        };
        camera_index.push(i);
    }
    let episodes: Vec<_> = dataset
        .episodes
        .iter()
        .filter(|e| options.include_failures || e.meta.success != Some(false))
        .filter(|e| {
            let n = kept.entry(e.tasks.first().cloned().unwrap_or_default()).or_default();
            *n += 1;
            options.per_task.is_none_or(|cap| *n <= cap)
        })
        .collect();
    if episodes.is_empty() {
        if options.per_task.is_some() && dataset.episodes.iter().any(|e| e.meta.success != Some(false)) {
            tracing::warn!(dataset = %root.display(), "adds nothing: the datasets before it fill --per-task");
            return Ok(Samples { tasks: tasks.map(<[String]>::to_vec).unwrap_or_default(), ..Samples::default() });
        }
        bail!("dataset {} has no successful episode to train on", root.display());
    }
    let vocabulary: Vec<String> = match tasks {
        Some(t) => t.to_vec(),
        None => {
            let mut t: Vec<String> = episodes.iter().flat_map(|e| e.tasks.clone()).collect();
            t.sort();
            t.dedup();
            t
        }
    };
    let mut resolver = TaskObjectResolver::default();
    let task_objects: Vec<Option<TaskObjects>> = episodes
        .iter()
        .map(|e| resolver.resolve(&e.meta.scene, e.tasks.first().map_or("", String::as_str), &privileged))
        .collect();
    // Every vocabulary task's objects in each episode's scene (a task of another scene
    // resolves to none, and its rows weigh nothing).
    let every_task: Vec<Vec<Option<TaskObjects>>> = match options.every_task_labels {
        true => episodes
            .iter()
            .map(|e| vocabulary.iter().map(|t| resolver.resolve(&e.meta.scene, t, &privileged)).collect())
            .collect(),
        false => vec![Vec::new(); episodes.len()],
    };
    let labelled = task_objects.iter().filter(|t| t.is_some()).count();
    if !privileged.is_empty() && labelled < episodes.len() {
        tracing::warn!(
            dataset = %root.display(),
            "{} of {} episodes have no object labels (their scene or task is not one the twin ships)",
            episodes.len() - labelled,
            episodes.len()
        );
    }
    let bar = batch::progress::bar(episodes.len() as u64, "reading", "episodes");
    let threads = options.threads.max(1).min(episodes.len());
    let per = episodes.len().div_ceil(threads);
    let parts: Vec<Result<Samples>> = std::thread::scope(|s| {
        let handles: Vec<_> = episodes
            .chunks(per)
            .zip(task_objects.chunks(per))
            .zip(every_task.chunks(per))
            .map(|((chunk, objects), every_task)| {
                let (dataset, vocabulary, camera_index, bar) = (&dataset, &vocabulary, &camera_index, &bar);
                s.spawn(move || {
                    let mut out = Samples::default();
                    for ((e, objects), every_task) in chunk.iter().zip(objects).zip(every_task) {
                        let task = e.tasks.first().cloned().unwrap_or_default();
                        let Some(t) = vocabulary.iter().position(|v| *v == task) else {
                            bail!("episode {} has task {task:?}, which the checkpoint was not trained on", e.index);
                        };
                        // Images only where a sample is cut (the targets read every frame).
                        let stride = options.stride.max(1);
                        let frames = dataset.read_episode_where(e.index, &|t| t % stride == 0)?;
                        let success = e.meta.success != Some(false);
                        let cut = Cut { camera_index, task: t as u16, success, objects: *objects, every_task };
                        out.append(episode_samples(&frames, &cut, options)?);
                        bar.inc(1);
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a reader thread panicked"))))
            .collect()
    });
    bar.finish_and_clear();
    let mut all = Samples { tasks: vocabulary, ..Samples::default() };
    for part in parts {
        all.append(part?);
    }
    Ok(all)
}

/// What one episode's samples are cut with.
struct Cut<'a> {
    camera_index: &'a [usize],
    task: u16,
    success: bool,
    /// The task's objects in the privileged poses, where the episode has labels.
    objects: Option<TaskObjects>,
    /// Every vocabulary task's objects in the episode's scene, in vocabulary order
    /// ([`SampleOptions::every_task_labels`]; empty without).
    every_task: &'a [Option<TaskObjects>],
}

fn episode_samples(frames: &[record::RecordedFrame], cut: &Cut<'_>, options: &SampleOptions) -> Result<Samples> {
    let (camera_index, task) = (cut.camera_index, cut.task);
    let values = super::advantage::value_targets(frames.len(), cut.success, options.value_horizon);
    let s = options.image_size;
    let image_len = 3 * camera_index.len() * s * s;
    let mut out = Samples { image_len, episodes: 1, frames: frames.len(), ..Samples::default() };
    for t in (0..frames.len()).step_by(options.stride.max(1)) {
        let f = &frames[t];
        let start = out.images.len();
        out.images.resize(start + image_len, 0);
        for (k, &ci) in camera_index.iter().enumerate() {
            let Some(img) = f.images.get(ci) else { bail!("frame {t} has no image for camera {ci}") };
            let dst = &mut out.images[start + k * 3 * s * s..start + (k + 1) * 3 * s * s];
            downsample_chw(&img.rgb, img.height, img.width, s, dst);
        }
        out.states.extend_from_slice(&f.state);
        out.times.push(t as f32 / 50.0);
        out.task.push(task);
        // Unlabelled data (demonstrations before any annotation) counts as positive.
        out.advantage.push(f.advantage.unwrap_or(true));
        out.values.push(values[t] as f32);
        let start = &frames[0].privileged_object_poses;
        let (label, weight) = label_of(cut.objects, &f.privileged_object_poses, start);
        out.object_labels.extend(label);
        out.label_weights.extend(weight);
        for objects in cut.every_task {
            let (label, weight) = label_of(*objects, &f.privileged_object_poses, start);
            out.task_labels.extend(label);
            out.task_label_weights.extend(weight);
        }
        for k in 0..options.horizon {
            out.actions.extend_from_slice(&frames[(t + k).min(frames.len() - 1)].action);
        }
    }
    Ok(out)
}

/// The label of `objects` in a frame whose privileged poses are `poses` (the episode's
/// first frame's are `start`), or zeros of weight zero where there is none.
fn label_of(objects: Option<TaskObjects>, poses: &[f32], start: &[f32]) -> ObjectLabel {
    let holds = |poses: &[f32], o: &TaskObjects| poses.len() >= (o.source.max(o.target) + 1) * OBJECT_POSE_LEN;
    match objects.filter(|o| holds(poses, o) && holds(start, o)) {
        Some(objects) => frame_label(poses, start, &objects),
        None => ([0.0; OBJECT_LABELS], [0.0; OBJECT_LABELS]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_actions_subtract_the_sample_state_from_the_arm_joints_only() {
        let state: Vec<f32> = (0..ROBOT_DOF).map(|d| d as f32).collect();
        // Two samples, chunks of two steps.
        let mut s = Samples {
            states: [state.clone(), state.iter().map(|v| v * 2.0).collect()].concat(),
            actions: (0..2 * 2 * ROBOT_DOF).map(|i| 100.0 + i as f32).collect(),
            ..Samples::default()
        };
        let before = s.actions.clone();
        s.make_actions_relative();
        for (i, (after, was)) in s.actions.iter().zip(&before).enumerate() {
            let (sample, d) = (i / (2 * ROBOT_DOF), i % ROBOT_DOF);
            let want = if GRIPPERS.contains(&d) { *was } else { was - s.states[sample * ROBOT_DOF + d] };
            assert_eq!(*after, want, "value {i}");
        }
    }

    #[test]
    fn whole_blocks_give_what_the_general_box_filter_gives() {
        // 12 x 8 to 4 x 4 (blocks of 3 x 2), values that round both ways.
        let (h, w) = (12, 8);
        let rgb: Vec<u8> = (0..h * w * 3).map(|i| (i * 97 % 256) as u8).collect();
        let mut fast = vec![0u8; 3 * 16];
        downsample_chw(&rgb, h, w, 4, &mut fast);
        let mut general = vec![0u8; 3 * 16];
        for oy in 0..4 {
            for ox in 0..4 {
                for c in 0..3 {
                    let mut sum = 0u32;
                    for y in oy * 3..oy * 3 + 3 {
                        for x in ox * 2..ox * 2 + 2 {
                            sum += u32::from(rgb[(y * w + x) * 3 + c]);
                        }
                    }
                    general[c * 16 + oy * 4 + ox] = ((sum + 3) / 6) as u8;
                }
            }
        }
        assert_eq!(fast, general);
    }

    #[test]
    fn downsampling_averages_blocks_into_channel_planes() {
        // 4x4 image: left half red 200, right half blue 100 -> 2x2.
        let mut rgb = vec![0u8; 4 * 4 * 3];
        for y in 0..4 {
            for x in 0..4 {
                let p = (y * 4 + x) * 3;
                if x < 2 { rgb[p] = 200 } else { rgb[p + 2] = 100 }
            }
        }
        let mut out = vec![0u8; 12];
        downsample_chw(&rgb, 4, 4, 2, &mut out);
        assert_eq!(&out[0..4], &[200, 0, 200, 0]);
        assert_eq!(&out[4..8], &[0, 0, 0, 0]);
        assert_eq!(&out[8..12], &[0, 100, 0, 100]);
    }
}
