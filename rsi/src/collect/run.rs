//! `embodirsi collect`: validated expert demonstrations into a LeRobot v3.0 dataset.
//!
//! Per subtask, attempts run in parallel in batches (attempt numbers in order) until the
//! wanted number is accepted or the attempt budget is spent; the accepted ones, in
//! attempt order, are then replayed bit for bit with the three cameras rendered at
//! 50 Hz and written through the recorder. The result does not depend on the number of
//! threads. Every attempt is logged to `attempts.jsonl` beside the dataset.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use motion::demo::DemoGenerator;
use motion::execute::{ObserverError, TickObserver};
use record::lerobot::{DatasetWriter, EpisodeWriter};
use record::{DataSource, EpisodeEvent, EpisodeMeta};
use serde::Serialize;
use sim_twin::render::{Camera, Renderer};
use sim_twin::{ArmKind, Scene, Station, Twin};

use super::attempts::{self, AttemptLog};
use crate::attribution::distribution::CollectionDistribution;

/// What to collect.
#[derive(Clone, Debug)]
pub struct CollectOptions {
    /// Dataset folder (must not hold a dataset yet).
    pub out: PathBuf,
    /// Arm model (of the default station).
    pub arm: ArmKind,
    /// The station, when not the default one of `arm` (a lab's station file).
    pub station: Option<Station>,
    /// Only this subtask; all of the scene's otherwise.
    pub task: Option<String>,
    /// Accepted demonstrations wanted per subtask.
    pub episodes: usize,
    /// Collection seed.
    pub seed: u64,
    /// Attempts allowed per subtask, as a multiple of `episodes`.
    pub attempt_factor: usize,
    /// Worker threads.
    pub threads: usize,
    /// Camera image side, px.
    pub image_size: usize,
    /// MP4 video instead of PNG images.
    pub video: bool,
    /// The collection distribution (eq. collection_distribution; `p_0` by default).
    pub distribution: CollectionDistribution,
    /// Collection round written to each episode.
    pub round: u32,
    /// Repair an attempt whose stored program fails on its reset (a fresh grasp, or the
    /// other arm); `false` rejects it, keeping every demonstration in the stored mode
    /// ([`DemoGenerator::without_repair`]).
    pub repair: bool,
    /// Spread of the DART detour on each arm joint during the reach, rad (0: none;
    /// [`motion::perturb`]). The recorded actions stay the program's clean targets.
    pub perturb_rad: f64,
    /// Collect only this shard's contiguous block of the subtasks (each subtask's
    /// attempts and seeds are its own, so the shards' datasets, merged in shard order,
    /// are the one-machine dataset); none: every subtask.
    pub shard: Option<crate::shard::Shard>,
}

impl CollectOptions {
    /// `episodes` demonstrations per subtask of every subtask into `out`, as `embodirsi
    /// collect` does by default: the Piper's default station, seed 0, three attempts per
    /// demonstration, every core, 224 px PNG images, the scene's own resets (p_0),
    /// round 0, repairs on, no DART detour, every subtask.
    pub fn new(out: PathBuf, episodes: usize) -> CollectOptions {
        CollectOptions {
            out,
            arm: ArmKind::Piper,
            station: None,
            task: None,
            episodes,
            seed: 0,
            attempt_factor: 3,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            image_size: 224,
            video: false,
            distribution: Default::default(),
            round: 0,
            repair: true,
            perturb_rad: 0.0,
            shard: None,
        }
    }
}

/// Per-subtask result.
#[derive(Clone, Debug, Serialize)]
pub struct CollectedTask {
    /// Task id.
    pub task: String,
    /// Attempts made.
    pub attempts: usize,
    /// Demonstrations written.
    pub accepted: usize,
    /// Rejections per validator.
    pub rejected_by: BTreeMap<String, usize>,
}

/// What `collect` did.
#[derive(Clone, Debug, Serialize)]
pub struct CollectReport {
    /// Scene id.
    pub scene: String,
    /// Dataset folder.
    pub out: PathBuf,
    /// Per subtask.
    pub tasks: Vec<CollectedTask>,
    /// Episodes in the dataset.
    pub episodes: u64,
    /// Frames written.
    pub frames: usize,
    /// Wall seconds.
    pub wall_s: f64,
}

/// Records every 50 Hz step's first tick as a dataset frame, labelled with the
/// program's clean target (the command less the program's perturbation, if any).
struct Recorder<'w, 'd> {
    episode: Option<EpisodeWriter<'d>>,
    renderer: &'w Renderer,
    cameras: &'w [Camera],
    last_step: Option<usize>,
    program: Option<&'w motion::sequencer::TimedProgram>,
}

impl TickObserver for Recorder<'_, '_> {
    fn observe(&mut self, twin: &Twin, record: &control::TickRecord, step: usize) -> Result<(), ObserverError> {
        if self.last_step == Some(step) {
            return Ok(());
        }
        self.last_step = Some(step);
        let mut labelled = *record;
        if let Some(p) = self.program {
            let offset = p.offset_at(step);
            for j in 0..control::DOF {
                labelled.command.position[j] -= offset[j];
            }
        }
        let frame = crate::cameras::recorded_frame(twin, self.renderer, self.cameras, &labelled)?;
        if let Some(e) = self.episode.as_mut() {
            e.push(frame)?;
        }
        Ok(())
    }
}

/// Runs the collection (see the module docs).
pub fn collect(scene: Scene, options: &CollectOptions, stop: &std::sync::atomic::AtomicBool) -> Result<CollectReport> {
    let t0 = std::time::Instant::now();
    if options.episodes == 0 {
        bail!("--episodes: 0 is invalid, expected at least 1");
    }
    if !(options.perturb_rad.is_finite() && options.perturb_rad >= 0.0) {
        bail!("--perturb-rad: {} is invalid, expected a spread of 0 rad or more", options.perturb_rad);
    }
    let name = scene.spec.name.clone();
    let settings = control::LoopConfig::default().validate().context("loop configuration")?;
    let station = match &options.station {
        Some(s) => s.clone(),
        None => Station::new(options.arm)?,
    };
    let generator = DemoGenerator::for_task(scene, station, settings, options.task.as_deref())?;
    let generator = if options.repair { generator } else { generator.without_repair() };
    let generator = generator.with_perturbation(motion::perturb::ReachPerturbation { sigma_rad: options.perturb_rad });
    let mut indices: Vec<usize> = match &options.task {
        Some(id) => vec![generator.task_index(id)?],
        None => (0..generator.tasks().len()).collect(),
    };
    if let Some(s) = options.shard {
        let block = s.block(indices.len());
        if block.is_empty() {
            bail!(
                "shard {} of {} has no subtask: there are {} to collect, so use at most {} shards",
                s.index(),
                s.count(),
                indices.len(),
                indices.len()
            );
        }
        indices = indices[block].to_vec();
    }
    let cameras = Camera::default_rig(options.image_size, options.image_size);
    let probe = generator.twin(0, &BTreeMap::new())?;
    let spec = crate::cameras::dataset_spec(&cameras, options.video, probe.scene());
    let mut writer = DatasetWriter::create(&options.out, spec)?;
    let mut log = AttemptFile::create(&options.out.join("attempts.jsonl"))?;
    let renderer = Renderer::new(&probe);
    drop(probe);
    let total = (indices.len() * options.episodes) as u64;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} demonstrations {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut tasks = Vec::new();
    let mut frames = 0;
    for index in indices {
        let task = generator.tasks()[index].clone();
        let instruction = task.instruction.clone();
        let budget = options.episodes * options.attempt_factor.max(1);
        let mut accepted = 0;
        let mut made = 0;
        let mut rejected_by = BTreeMap::new();
        while accepted < options.episodes && made < budget {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(interrupted(&writer, &options.out));
            }
            bar.set_message(format!("{} (attempt {made})", task.id));
            // A batch as large as the work still wanted, at least one and at most four per
            // thread (a stop waits for one batch). Attempts are numbered, so the dataset
            // does not depend on the batch size.
            let size = (options.episodes - accepted).clamp(options.threads, 4 * options.threads).min(budget - made);
            let numbers: Vec<u64> = (made as u64..(made + size) as u64).collect();
            let ranges = |k: u64| options.distribution.ranges_for(options.seed, &task.id, k).0;
            let batch = attempts::run(&generator, index, options.seed, &numbers, &ranges, options.threads, &|_| {})?;
            for t in batch {
                if stop.load(std::sync::atomic::Ordering::Relaxed) {
                    return Err(interrupted(&writer, &options.out));
                }
                made += 1;
                let mut line = AttemptLog::of(&name, &t);
                line.hard_region = options.distribution.ranges_for(options.seed, &task.id, t.number).1;
                if accepted < options.episodes && t.attempt.accepted() {
                    let mut recorder = Recorder {
                        episode: Some(writer.begin_episode(&instruction)?),
                        renderer: &renderer,
                        cameras: &cameras,
                        last_step: None,
                        program: t.attempt.program.as_ref(),
                    };
                    let (twin, result) = generator.replay(&t.attempt, &ranges(t.number), &mut recorder)?;
                    let report = result.with_context(|| {
                        format!("{} attempt {}: the replay diverged from the validated run", task.id, t.number)
                    })?;
                    let episode = recorder.episode.take().context("the episode writer went missing")?;
                    frames += episode.frames();
                    let meta = EpisodeMeta {
                        task: instruction.clone(),
                        scene: name.clone(),
                        config_id: line.config_id.clone(),
                        seed: t.attempt.seed,
                        round: options.round,
                        data_source: DataSource::Demo,
                        success: Some(true),
                        episode_id: format!("{}-{:016x}", line.config_id, twin.state_hash()),
                        reset: line.reset.clone(),
                        events: report.events.iter().filter_map(|e| EpisodeEvent::from_loop(e, 0)).collect(),
                    };
                    let index = episode.finish(&meta)?;
                    line.episode_index = Some(index as usize);
                    accepted += 1;
                    bar.inc(1);
                } else if let Err(r) = &t.attempt.outcome {
                    *rejected_by.entry(r.validator.as_str().to_string()).or_insert(0) += 1;
                }
                log.write(&line)?;
                if accepted >= options.episodes {
                    break;
                }
            }
        }
        if accepted < options.episodes {
            tracing::warn!("{}: {accepted} of {} demonstrations after {made} attempts", task.id, options.episodes);
        }
        tasks.push(CollectedTask { task: task.id.clone(), attempts: made, accepted, rejected_by });
    }
    bar.finish_and_clear();
    writer.flush()?;
    Ok(CollectReport {
        scene: name,
        out: options.out.clone(),
        tasks,
        episodes: writer.episodes(),
        frames,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// The error of a stopped collection, once the episodes already finished are committed,
/// so that the count it says is the count on disk.
fn interrupted(writer: &DatasetWriter, out: &Path) -> anyhow::Error {
    match writer.flush() {
        Ok(()) => anyhow::anyhow!("interrupted: {} episodes are committed in {}", writer.episodes(), out.display()),
        Err(e) => anyhow::anyhow!("interrupted, and committing the finished episodes failed: {e}"),
    }
}

/// `attempts.jsonl`, one line per attempt, flushed as it goes (a crash keeps the log).
struct AttemptFile(std::io::BufWriter<std::fs::File>);

impl AttemptFile {
    fn create(path: &Path) -> Result<AttemptFile> {
        let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Ok(AttemptFile(std::io::BufWriter::new(f)))
    }

    fn write(&mut self, line: &AttemptLog) -> Result<()> {
        serde_json::to_writer(&mut self.0, line)?;
        self.0.write_all(b"\n")?;
        self.0.flush()?;
        Ok(())
    }
}
