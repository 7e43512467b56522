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
    /// Run one shard: every `count`-th rollout of the task-major list (task after task,
    /// rollout after rollout), each with its own number and seed. A shard keeps every
    /// success in its dataset; [`merge_shards`] picks the retained ones.
    pub shard: Option<crate::shard::Shard>,
}

/// What a shard's folder says of the plan it ran (`shard.json`), so that a merge joins
/// only shards of one plan, each once.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardPlan {
    /// This shard.
    pub index: u32,
    /// Shards in all.
    pub count: u32,
    /// The scene.
    pub scene: String,
    /// The subtasks, in the plan's order.
    pub tasks: Vec<String>,
    /// Rollouts per subtask.
    pub per_task: usize,
    /// Successes kept per subtask once merged.
    pub retain: usize,
    /// Seed of the resets.
    pub seed: u64,
    /// Round number.
    pub round: u32,
}

/// The file a shard's plan is in.
pub const SHARD_FILE: &str = "shard.json";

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
    let indices: Vec<usize> = (0..generator.tasks().len()).filter(|i| only.is_none_or(|o| o == *i)).collect();
    if let Some(shard) = plan.shard {
        let record = ShardPlan {
            index: shard.index(),
            count: shard.count(),
            scene: scene.spec.name.clone(),
            tasks: indices.iter().map(|&i| generator.tasks()[i].id.clone()).collect(),
            per_task: plan.per_task,
            retain: plan.retain,
            seed: plan.seed,
            round: plan.round,
        };
        record::durable::write_atomic(&dir.join(SHARD_FILE), serde_json::to_string_pretty(&record)?.as_bytes())?;
    }
    // A shard keeps every success: which ones the round retains depends on the others'.
    let keep = if plan.shard.is_some() { usize::MAX } else { plan.retain };
    for (position, &index) in indices.iter().enumerate() {
        let task = &generator.tasks()[index];
        let seed_of = |j: u64| motion::demo::attempt_seed(plan.seed ^ ROLLOUT_SALT, &task.id, j);
        let mine: Vec<usize> =
            (0..plan.per_task).filter(|j| plan.shard.is_none_or(|s| s.owns(position * plan.per_task + j))).collect();
        let episodes = batch::pool::map_in_order(mine.len(), threads, "rollout", make, |policy, k| {
            let j = mine[k];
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
            if let Some(replay) = ep.replay.take().filter(|_| t.retained < keep) {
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

/// Joins the folders of a sharded `rollouts` run into `out` as the one-process run would
/// have written it: every record in task and rollout order, and in `out/data` the first
/// `retain` successes of each subtask in that order, frame for frame the shards' (each
/// episode is the same replay wherever it ran). Refuses shards of other plans, a missing
/// or doubled shard, and a shard cut short.
pub fn merge_shards(shards: &[PathBuf], out: &Path) -> Result<RolloutSummary> {
    let mut plans = Vec::new();
    for s in shards {
        let path = s.join(SHARD_FILE);
        let text =
            std::fs::read_to_string(&path).with_context(|| format!("{}: not a rollouts shard", path.display()))?;
        plans.push(serde_json::from_str::<ShardPlan>(&text).with_context(|| format!("{}", path.display()))?);
    }
    let Some(first) = plans.first().cloned() else { anyhow::bail!("no shards to merge") };
    for (p, s) in plans.iter().zip(shards) {
        if (ShardPlan { index: first.index, ..p.clone() }) != first {
            anyhow::bail!("{}: a shard of another plan than {}'s", s.display(), shards[0].display());
        }
    }
    let mut indices: Vec<u32> = plans.iter().map(|p| p.index).collect();
    indices.sort_unstable();
    if let Some(missing) = (0..first.count).find(|i| indices.binary_search(i).is_err()) {
        anyhow::bail!("shard {missing} of {} is missing", first.count);
    }
    if indices.len() != first.count as usize {
        anyhow::bail!("a shard is given twice ({} folders for {} shards)", indices.len(), first.count);
    }
    let mut records: Vec<(usize, RolloutRecord)> = Vec::new();
    for (i, s) in shards.iter().enumerate() {
        records.extend(self::records(s)?.into_iter().map(|r| (i, r)));
    }
    let position = |task: &str| first.tasks.iter().position(|t| t == task);
    if let Some((i, r)) = records.iter().find(|(_, r)| position(&r.task).is_none()) {
        anyhow::bail!("{}: a record of {}, which its plan does not hold", shards[*i].display(), r.task);
    }
    records.sort_by_key(|(_, r)| (position(&r.task), r.number));
    for task in &first.tasks {
        let numbers: Vec<u64> = records.iter().filter(|(_, r)| &r.task == task).map(|(_, r)| r.number).collect();
        if numbers != (0..first.per_task as u64).collect::<Vec<_>>() {
            anyhow::bail!(
                "{task}: the shards hold rollouts {numbers:?}, not 0..{} (a shard cut short?)",
                first.per_task
            );
        }
    }
    let datasets: Vec<record::lerobot::Dataset> =
        shards.iter().map(|s| record::lerobot::Dataset::open(&s.join("data"))).collect::<Result<_, _>>()?;
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    let data = out.join("data");
    let mut writer = DatasetWriter::create(&data, record::lerobot::joint_spec(&datasets)?)?;
    let path = out.join("rollouts.jsonl");
    let mut log = std::io::BufWriter::new(std::fs::File::create(&path).with_context(|| format!("{}", path.display()))?);
    let mut tasks: Vec<RolloutTask> = first
        .tasks
        .iter()
        .map(|t| RolloutTask { task: t.clone(), rollouts: 0, successes: 0, corrected_successes: 0, retained: 0 })
        .collect();
    for (shard, mut r) in records {
        let t = &mut tasks[position(&r.task).unwrap_or_default()];
        t.rollouts += 1;
        let in_shard = r.episode_index.take();
        if r.success {
            t.successes += 1;
            t.corrected_successes += usize::from(r.corrections_executed > 0);
        }
        if let Some(e) = in_shard.filter(|_| r.success && t.retained < first.retain) {
            let d = &datasets[shard];
            let episode =
                d.episodes.iter().find(|x| x.index == e).with_context(|| {
                    format!("{}: no episode {e} for {} rollout {}", d.root.display(), r.task, r.number)
                })?;
            r.episode_index = Some(writer.write_episode(&episode.meta, &d.read_episode(e)?)?);
            t.retained += 1;
        }
        serde_json::to_writer(&mut log, &r)?;
        log.write_all(b"\n")?;
    }
    log.flush()?;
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
