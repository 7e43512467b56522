//! A round's monitored rollouts (`D_k^roll` and the attribution records): the current
//! checkpoint runs every subtask from p_0 resets under the monitor with Collaborative
//! Error Correction; the successful episodes (corrected ones included) are kept in the
//! stage's dataset up to the round's quota, every episode's record, its final failure
//! attributed, goes to `rollouts.jsonl`.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use motion::demo::DemoGenerator;
use record::EpisodeMeta;
use record::lerobot::DatasetWriter;
use serde::{Deserialize, Serialize};
use sim_twin::render::{Camera, Renderer};

use crate::attribution::{self, Attribution, RolloutRecord};
use crate::eval::MakePolicy;
use crate::monitor::judge::ExternalJudge;
use crate::monitored::{MonitoredOptions, run_monitored};

/// Salt of the rollout reset seeds (disjoint from collection and evaluation).
pub const ROLLOUT_SALT: u64 = 0x524f_4c4c << 24;

/// What the stage runs.
#[derive(Clone, Debug)]
pub struct RolloutPlan {
    /// Monitored rollouts per subtask.
    pub per_task: usize,
    /// Successful episodes kept per subtask, at most.
    pub retain: usize,
    /// Seed of the resets.
    pub seed: u64,
    /// Round number written to the episodes.
    pub round: u32,
    /// Recorded camera side, px.
    pub image_size: usize,
    /// How each rollout runs.
    pub monitored: MonitoredOptions,
    /// A judge process for attribution (programmatic if none).
    pub judge: Option<String>,
    /// Only this subtask (by id); every one of the generator's otherwise.
    pub task: Option<String>,
}

/// Per subtask.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RolloutTask {
    /// Task id.
    pub task: String,
    /// Rollouts run.
    pub rollouts: usize,
    /// Final successes.
    pub successes: usize,
    /// Successes after at least one executed correction.
    pub corrected_successes: usize,
    /// Episodes kept in the dataset.
    pub retained: usize,
}

/// What the stage did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RolloutSummary {
    /// The dataset of retained episodes.
    pub dataset: PathBuf,
    /// Per subtask.
    pub tasks: Vec<RolloutTask>,
}

/// Runs the stage into `dir` (`data/`, `rollouts.jsonl`) with the policies `make` makes
/// (a built-in checkpoint in process, or a policy server's client: an external model gets
/// the same monitor and corrections). Per subtask the rollouts run on `threads` workers
/// (each with its own policy from `make`) without rendering; the
/// successful ones, in rollout order up to the quota, are then replayed bit for bit
/// with the cameras rendered and written, so the dataset does not depend on the
/// number of threads and failed rollouts cost no rendering.
pub fn run(
    generator: &DemoGenerator,
    make: &MakePolicy<'_>,
    dir: &Path,
    plan: &RolloutPlan,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<RolloutSummary> {
    let probe = generator.twin(0, &Default::default())?;
    let scene = probe.scene().clone();
    let cameras = Camera::default_rig(plan.image_size, plan.image_size);
    let data = dir.join("data");
    let mut writer = DatasetWriter::create(&data, crate::cameras::dataset_spec(&cameras, false, &scene))?;
    let renderer = Renderer::new(&probe);
    drop(probe);
    let mut judge = plan.judge.as_deref().map(ExternalJudge::spawn).transpose()?;
    let monitored = MonitoredOptions { keep_replay: true, ..plan.monitored.clone() };
    let period = control::LoopConfig::default().validate().context("loop configuration")?.period_ns;
    let path = dir.join("rollouts.jsonl");
    let mut log = std::io::BufWriter::new(std::fs::File::create(&path).with_context(|| format!("{}", path.display()))?);
    let mut tasks = Vec::new();
    let only = plan.task.as_deref().map(|id| generator.task_index(id)).transpose()?;
    for (index, task) in generator.tasks().iter().enumerate().filter(|(i, _)| only.is_none_or(|o| o == *i)) {
        let seed_of = |j: u64| motion::demo::attempt_seed(plan.seed ^ ROLLOUT_SALT, &task.id, j);
        let episodes = batch::pool::map_in_order(plan.per_task, threads, "rollout", make, |policy, j| {
            let mut ep =
                run_monitored(generator, index, seed_of(j as u64), j as u64, policy.as_mut(), &monitored, None)?;
            if !ep.record.success {
                ep.replay = None; // failures feed attribution only
            }
            progress();
            Ok(ep)
        })?;
        let mut t =
            RolloutTask { task: task.id.clone(), rollouts: 0, successes: 0, corrected_successes: 0, retained: 0 };
        for mut ep in episodes {
            t.rollouts += 1;
            if ep.record.success {
                t.successes += 1;
                t.corrected_successes += usize::from(ep.record.corrections_executed > 0);
            }
            if let Some(replay) = ep.replay.take().filter(|_| t.retained < plan.retain) {
                let mut twin = generator.twin(ep.record.seed, &Default::default())?;
                let mut episode = writer.begin_episode(&task.instruction)?;
                let mut frame = |twin: &sim_twin::Twin, r: &control::TickRecord| -> Result<()> {
                    episode.push(crate::cameras::recorded_frame(twin, &renderer, &cameras, r)?)?;
                    Ok(())
                };
                crate::monitored::replay(&mut twin, &replay, period, &mut frame)
                    .with_context(|| format!("{} rollout {}", task.id, ep.record.number))?;
                let config_id = crate::collect::attempts::config_id(&scene.spec.name, &task.id, ep.record.seed);
                let meta = EpisodeMeta {
                    task: task.instruction.clone(),
                    scene: scene.spec.name.clone(),
                    episode_id: format!("{config_id}-rollout-r{}", plan.round),
                    config_id,
                    seed: ep.record.seed,
                    round: plan.round,
                    data_source: ep.data_source,
                    success: Some(true),
                    reset: ep.record.reset.clone(),
                    events: ep.events.clone(),
                };
                ep.record.episode_index = Some(episode.finish(&meta)?);
                t.retained += 1;
            }
            ep.record.attribution = match judge.as_mut() {
                Some(j) if ep.record.final_failure() => {
                    let request = serde_json::json!({
                        "kind": "attribute", "task": task.id, "instruction": task.instruction,
                        "record": ep.record, "events": ep.events,
                    });
                    let a = j.attribute(&request)?;
                    Some(Attribution {
                        subject: a.subject,
                        confidence: a.confidence,
                        by: "judge".into(),
                        reason: a.reason,
                    })
                }
                _ => attribution::attribute(&ep.record),
            };
            serde_json::to_writer(&mut log, &ep.record)?;
            log.write_all(b"\n")?;
            log.flush()?;
        }
        tasks.push(t);
    }
    writer.flush()?;
    Ok(RolloutSummary { dataset: data, tasks })
}

/// Reads a stage's records back.
pub fn records(dir: &Path) -> Result<Vec<RolloutRecord>> {
    let path = dir.join("rollouts.jsonl");
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| serde_json::from_str(l).with_context(|| format!("{} line {}", path.display(), i + 1)))
        .collect()
}
