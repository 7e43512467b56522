//! `embodirsi bench learn`: does the built-in policy learn from our demonstrations,
//! and does more data help? Collects the largest budget of validated demonstrations per
//! subtask once, trains a checkpoint per budget (each larger budget starting from the
//! previous checkpoint, as the paper's rounds do, or from scratch) and evaluates each with the
//! autonomous protocol. Every stage is kept on disk and reused by a rerun; a checkpoint
//! there that was trained with other settings (another `--gripper-weight`, say) is refused
//! with the settings named ([`learner::train::differing_settings`]), never reported
//! as this run's.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use sim_twin::{ArmKind, Scene, Station};

use crate::eval::oracle::OracleObjects;
use crate::eval::rollout::{ChunkSource, InProcess, RolloutOptions};
use crate::eval::{EvalOptions, evaluate};
use learner::checkpoint::CheckpointPaths;
use learner::model::BuiltinPolicy;
use learner::train::{TrainOptions, train};

/// What to run.
#[derive(Clone, Debug)]
pub struct LearnBench {
    /// Output folder (demos/, ckpt-B/, eval-B/; ckpt-B-train-seed-S/ and
    /// eval-B-train-seed-S/ when the training seed is not the collection's).
    pub out: PathBuf,
    /// Arm model.
    pub arm: ArmKind,
    /// Demonstrations per subtask of each checkpoint, ascending (paper: 50, 200).
    pub budgets: Vec<usize>,
    /// Evaluation episodes per subtask.
    pub eval_episodes: u32,
    /// Collection and evaluation seed.
    pub seed: u64,
    /// Worker threads.
    pub threads: usize,
    /// Camera image side of the collected dataset and of evaluation, px.
    pub image_size: usize,
    /// Training settings (datasets, out, init, per_task are set per budget); its
    /// `epochs` are the first budget's, its `seed` the training seed (initialisation,
    /// shuffles, shifts), which may differ from [`Self::seed`]: another training seed on
    /// the same demonstrations gets its own checkpoint folders beside the others.
    pub train: TrainOptions,
    /// Fine-tune each later budget from the previous budget's checkpoint for this many
    /// epochs (folders `ckpt-B-finetuned`). `None`, the default: every budget trains
    /// from scratch for `train.epochs`, the same recipe on more data.
    pub finetune_later: Option<u32>,
    /// Evaluation episode limit, s.
    pub max_seconds: f64,
    /// Steps executed of each chunk before the next request (`None`: the whole chunk).
    pub replan_steps: Option<u64>,
    /// Temporal ensembling of the replies (decay per step), see [`RolloutOptions`].
    pub temporal_ensemble: Option<f64>,
    /// DART reach perturbation of the collection, rad (`collect --perturb-rad`; 0: none).
    pub perturb_rad: f64,
    /// Also evaluate each checkpoint (which must have an object head) with the true
    /// object poses ([`crate::eval::oracle`], into `eval-B-oracle/`): the upper-bound
    /// diagnostic, reported beside the policy's figures, never as them.
    pub oracle_beside: bool,
}

/// Figures of one budget.
#[derive(Clone, Debug, Serialize)]
pub struct BudgetFigures {
    /// Demonstrations per subtask.
    pub demos_per_task: usize,
    /// Training samples.
    pub samples: usize,
    /// Epochs.
    pub epochs: u32,
    /// Wall minutes per epoch.
    pub minutes_per_epoch: f64,
    /// Process CPU minutes of this checkpoint's epochs (not of its start, nor of reading
    /// the dataset), from its history; `None` for checkpoints older than that record.
    pub train_cpu_minutes: Option<f64>,
    /// Last epoch's loss.
    pub final_loss: Option<f64>,
    /// Success per subtask, %.
    pub success_percent: Vec<(String, f64)>,
    /// Scene mean over subtasks, %.
    pub scene_mean_percent: f64,
    /// Sample SD over subtasks, %.
    pub scene_sd_percent: Option<f64>,
    /// The upper-bound diagnostic's success per subtask, % (with
    /// [`LearnBench::oracle_beside`]): the same head on the true object poses. Not a
    /// policy result.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub oracle_success_percent: Option<Vec<(String, f64)>>,
    /// The diagnostic's scene mean, %.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub oracle_scene_mean_percent: Option<f64>,
}

/// The whole benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct LearnReport {
    /// Scene.
    pub scene: String,
    /// What the demonstrations were collected with.
    pub collection: CollectionKey,
    /// Wall seconds collecting (0 when reused).
    pub collect_s: f64,
    /// [`demos_digest`] of the demonstrations trained on: two runs with the same digest
    /// trained on the same episodes, whatever build or folder collected them.
    pub demos_digest: String,
    /// Per budget.
    pub budgets: Vec<BudgetFigures>,
}

/// File in the output folder naming what its demonstrations were collected with.
const COLLECTION_FILE: &str = "collection.json";

/// What a collection depends on besides the budget, so that a rerun never mixes in
/// demonstrations made otherwise ([`check_collection`]).
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct CollectionKey {
    /// The twin's `sim_twin::PHYSICS_REVISION`.
    pub physics_revision: u32,
    /// Arm model.
    pub arm: ArmKind,
    /// Collection seed.
    pub seed: u64,
    /// Camera image side, px.
    pub image_size: usize,
    /// DART reach perturbation, rad (0: none).
    pub perturb_rad: f64,
}

/// File of folders written before [`COLLECTION_FILE`]: the physics revision alone (their
/// collections were never perturbed).
const LEGACY_PHYSICS_FILE: &str = "physics_revision";

/// Checks that the folder's demonstrations were collected as `key` asks and records `key`.
/// Stages made with another physics revision are cleared (demonstrations, checkpoints,
/// evaluations: they no longer describe this twin); a folder collected with other settings
/// (arm, seed, image size, perturbation) is refused, never cleared, so no collection is
/// lost to a mistyped flag.
fn check_collection(out: &Path, key: &CollectionKey) -> Result<()> {
    let marker = out.join(COLLECTION_FILE);
    let stored: Option<CollectionKey> = match std::fs::read_to_string(&marker) {
        Ok(text) => Some(serde_json::from_str(&text).with_context(|| format!("{} is not ours", marker.display()))?),
        // Before the key, only the revision was recorded and nothing was perturbed.
        Err(_) => std::fs::read_to_string(out.join(LEGACY_PHYSICS_FILE))
            .ok()
            .and_then(|s| s.trim().parse::<u32>().ok())
            .map(|physics_revision| CollectionKey { physics_revision, perturb_rad: 0.0, ..key.clone() }),
    };
    let has_stages = |out: &Path| {
        std::fs::read_dir(out).into_iter().flatten().flatten().any(|e| is_stage(&e.file_name().to_string_lossy()))
    };
    match stored {
        Some(stored) if stored == *key => {}
        // Nothing says how these were made: clearing them could lose a collection.
        None if has_stages(out) => bail!(
            "{} holds demonstrations or checkpoints but no {COLLECTION_FILE} saying what they were collected \
             with; give another --out, or write {} as {}",
            out.display(),
            marker.display(),
            serde_json::to_string(key)?
        ),
        Some(stored) if stored.physics_revision == key.physics_revision => bail!(
            "{} holds demonstrations collected with {} (this run asks for {}); give another --out or remove the folder",
            out.display(),
            serde_json::to_string(&stored)?,
            serde_json::to_string(key)?
        ),
        _ => forget_stages(out)?,
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(&marker, serde_json::to_string_pretty(key)?).with_context(|| format!("writing {}", marker.display()))
}

/// Whether `name` in an output folder is one of our stages: the demonstrations, a
/// checkpoint or an evaluation.
fn is_stage(name: &str) -> bool {
    name == "demos" || name.starts_with("ckpt-") || name.starts_with("eval-")
}

/// Removes the folder's demonstrations, checkpoints and evaluations (nothing else).
fn forget_stages(out: &Path) -> Result<()> {
    if !out.exists() {
        return Ok(());
    }
    for entry in std::fs::read_dir(out).with_context(|| format!("reading {}", out.display()))? {
        let path = entry?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
        if path.is_dir() && is_stage(&name) {
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("{} (made with another physics revision)", path.display()))?;
        }
    }
    Ok(())
}

/// What tells a budget's checkpoint and evaluation folders of another training seed
/// from the collection seed's (empty for that one, so earlier folders keep their names).
fn stage_suffix(collection_seed: u64, train_seed: u64) -> String {
    if train_seed == collection_seed { String::new() } else { format!("-train-seed-{train_seed}") }
}

/// A budget's checkpoint and evaluation folders are `ckpt-NAME` and `eval-NAME`: the
/// budget, whether it was fine-tuned from the previous budget's checkpoint, and the
/// training seed where it is not the collection's.
fn budget_name(budget: usize, finetuned: bool, collection_seed: u64, train_seed: u64) -> String {
    let finetuned = if finetuned { "-finetuned" } else { "" };
    format!("{budget}{finetuned}{}", stage_suffix(collection_seed, train_seed))
}

/// Runs the benchmark.
pub fn run(scene: &Scene, bench: &LearnBench) -> Result<LearnReport> {
    let Some(&largest) = bench.budgets.iter().max() else { bail!("give at least one budget") };
    let demos = bench.out.join("demos");
    let stop = std::sync::atomic::AtomicBool::new(false);
    let t0 = std::time::Instant::now();
    let key = CollectionKey {
        physics_revision: sim_twin::PHYSICS_REVISION,
        arm: bench.arm,
        seed: bench.seed,
        image_size: bench.image_size,
        perturb_rad: bench.perturb_rad,
    };
    check_collection(&bench.out, &key)?;
    let have = record::lerobot::Dataset::open(&demos).ok().map(|d| d.episodes.len());
    let wanted = largest * scene.spec.tasks.len();
    let collect_s = if have.is_some_and(|n| n >= wanted) {
        0.0
    } else {
        if demos.exists() {
            std::fs::remove_dir_all(&demos)
                .with_context(|| format!("{} (an unfinished collection)", demos.display()))?;
        }
        let options = crate::collect::run::CollectOptions {
            out: demos.clone(),
            arm: bench.arm,
            task: None,
            episodes: largest,
            seed: bench.seed,
            attempt_factor: 3,
            threads: bench.threads,
            image_size: bench.image_size,
            video: false,
            distribution: Default::default(),
            round: 0,
            repair: true,
            station: None,
            perturb_rad: bench.perturb_rad,
            shard: None,
        };
        crate::collect::run::collect(scene.clone(), &options, &stop)?;
        t0.elapsed().as_secs_f64()
    };
    let station = Station::new(bench.arm)?;
    let mut budgets: Vec<usize> = bench.budgets.clone();
    budgets.sort_unstable();
    budgets.dedup();
    let mut previous: Option<PathBuf> = None;
    let mut figures = Vec::new();
    for b in budgets {
        let finetune = if figures.is_empty() { None } else { bench.finetune_later };
        let name = budget_name(b, finetune.is_some(), bench.seed, bench.train.seed);
        let ckpt = bench.out.join(format!("ckpt-{name}"));
        let paths = CheckpointPaths { dir: ckpt.clone() };
        let resume = paths.config().exists();
        // Folders of earlier builds hold fine-tuned checkpoints under the plain name.
        if resume && paths.read_config()?.init.is_some() != finetune.is_some() {
            bail!(
                "{} was {}: move it away, or run with{} --finetune-later",
                ckpt.display(),
                if finetune.is_some() {
                    "trained from scratch"
                } else {
                    "fine-tuned from a smaller budget's checkpoint"
                },
                if finetune.is_some() { "out" } else { "" }
            );
        }
        let options = TrainOptions {
            datasets: vec![demos.clone()],
            out: ckpt.clone(),
            init: if resume || finetune.is_none() { None } else { previous.clone() },
            resume,
            per_task: Some(b),
            epochs: finetune.unwrap_or(bench.train.epochs),
            ..bench.train.clone()
        };
        let trained = train(&options)?;
        // From the checkpoint's own history, so a reused checkpoint reports what its
        // training took, not this run's reading of it.
        let history = CheckpointPaths { dir: ckpt.clone() }.read_config()?.history;
        let minutes_per_epoch = history.iter().map(|e| e.seconds).sum::<f64>() / 60.0 / history.len().max(1) as f64;
        let cpu_minutes: Option<f64> = history.iter().map(|e| e.cpu_seconds).sum::<Option<f64>>().map(|s| s / 60.0);
        let eval_dir = bench.out.join(format!("eval-{name}"));
        let rollout = RolloutOptions {
            max_seconds: bench.max_seconds,
            image_size: bench.image_size,
            replan_steps: bench.replan_steps,
            temporal_ensemble: bench.temporal_ensemble,
            ..Default::default()
        };
        let eval = EvalOptions {
            tasks: Vec::new(),
            episodes: bench.eval_episodes,
            seed: bench.seed,
            threads: bench.threads,
            rollout,
            shard: None,
            watch: None,
        };
        let dir = ckpt.clone();
        let make = move || -> Result<Box<dyn ChunkSource>> { Ok(Box::new(InProcess(BuiltinPolicy::load(&dir)?))) };
        let report = evaluate(scene, &station, &ckpt.display().to_string(), &eval, &make, &|_| {})?;
        std::fs::create_dir_all(&eval_dir)?;
        std::fs::write(eval_dir.join("report.json"), serde_json::to_string_pretty(&report)?)?;
        crate::eval::write_views(&report, scene, &eval_dir)?;
        let oracle = match bench.oracle_beside {
            false => None,
            true => {
                let dir = ckpt.clone();
                let make = move || -> Result<Box<dyn ChunkSource>> { Ok(Box::new(OracleObjects::load(&dir)?)) };
                let policy = format!("{} with {}", ckpt.display(), crate::eval::oracle::ORACLE_NAME);
                let report = evaluate(scene, &station, &policy, &eval, &make, &|_| {})?;
                let oracle_dir = bench.out.join(format!("eval-{name}-oracle"));
                std::fs::create_dir_all(&oracle_dir)?;
                std::fs::write(oracle_dir.join("report.json"), serde_json::to_string_pretty(&report)?)?;
                crate::eval::write_views(&report, scene, &oracle_dir)?;
                Some(report)
            }
        };
        let scene_result = report.scenes.first();
        figures.push(BudgetFigures {
            demos_per_task: b,
            samples: trained.samples,
            epochs: trained.epochs,
            minutes_per_epoch,
            train_cpu_minutes: cpu_minutes,
            final_loss: trained.last_loss,
            success_percent: report.tasks.iter().map(|t| (t.task.clone(), t.success_percent)).collect(),
            scene_mean_percent: scene_result.map_or(0.0, |s| s.mean_percent),
            scene_sd_percent: scene_result.and_then(|s| s.sd_percent),
            oracle_success_percent: oracle
                .as_ref()
                .map(|r| r.tasks.iter().map(|t| (t.task.clone(), t.success_percent)).collect()),
            oracle_scene_mean_percent: oracle.as_ref().and_then(|r| r.scenes.first().map(|s| s.mean_percent)),
        });
        previous = Some(ckpt);
    }
    let demos_digest = demos_digest(&record::lerobot::Dataset::open(&demos)?);
    Ok(LearnReport { scene: scene.spec.name.clone(), collection: key, collect_s, demos_digest, budgets: figures })
}

/// The first 16 hex digits of the SHA-256 of a dataset's episode ids in index order. A
/// collected episode's id is its reset's config id and the twin's state hash at its end,
/// so the digest tells two collections apart even when their settings agree.
pub fn demos_digest(dataset: &record::lerobot::Dataset) -> String {
    use sha2::Digest;
    let mut hash = sha2::Sha256::new();
    for e in &dataset.episodes {
        hash.update(e.meta.episode_id.as_bytes());
        hash.update(b"\n");
    }
    hash.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(perturb_rad: f64) -> CollectionKey {
        CollectionKey {
            physics_revision: sim_twin::PHYSICS_REVISION,
            arm: ArmKind::Piper,
            seed: 0,
            image_size: 96,
            perturb_rad,
        }
    }

    #[test]
    fn another_training_seed_gets_its_own_stage_folders_and_the_collection_seed_the_old_names() {
        assert_eq!(stage_suffix(3, 3), "");
        assert_eq!(stage_suffix(3, 1), "-train-seed-1");
        assert_eq!(budget_name(200, false, 3, 3), "200");
        assert_eq!(budget_name(200, true, 3, 1), "200-finetuned-train-seed-1");
    }

    #[test]
    fn stages_of_another_physics_revision_are_cleared_other_settings_refused_and_a_match_kept() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        for d in ["demos", "ckpt-50", "eval-50", "notes"] {
            std::fs::create_dir_all(out.join(d)).unwrap();
        }
        let old_physics = CollectionKey { physics_revision: 1, ..key(0.0) };
        std::fs::write(out.join(COLLECTION_FILE), serde_json::to_string(&old_physics).unwrap()).unwrap();
        check_collection(out, &key(0.0)).unwrap();
        for d in ["demos", "ckpt-50", "eval-50"] {
            assert!(!out.join(d).exists(), "{d} was made with physics revision 1");
        }
        assert!(out.join("notes").exists(), "only our own stages are cleared");
        std::fs::create_dir_all(out.join("demos")).unwrap();
        check_collection(out, &key(0.0)).unwrap();
        assert!(out.join("demos").exists(), "made under this key: kept");
        let e = check_collection(out, &key(0.03)).unwrap_err();
        assert!(format!("{e:#}").contains("another --out"), "{e:#}");
        assert!(out.join("demos").exists(), "a collection made otherwise is refused, not removed");
    }

    #[test]
    fn demonstrations_without_a_record_of_their_settings_are_refused_not_cleared() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        check_collection(&out.join("fresh"), &key(0.0)).unwrap();
        assert!(out.join("fresh").join(COLLECTION_FILE).exists(), "a new folder is keyed");
        std::fs::create_dir_all(out.join("linked/demos")).unwrap();
        let e = check_collection(&out.join("linked"), &key(0.0)).unwrap_err();
        assert!(format!("{e:#}").contains("no collection.json"), "{e:#}");
        assert!(out.join("linked/demos").exists(), "nothing is removed");
    }

    #[test]
    fn a_folder_from_before_the_key_keeps_its_unperturbed_collection() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        std::fs::create_dir_all(out.join("demos")).unwrap();
        std::fs::write(out.join(LEGACY_PHYSICS_FILE), sim_twin::PHYSICS_REVISION.to_string()).unwrap();
        assert!(check_collection(out, &key(0.03)).is_err(), "it was never perturbed");
        check_collection(out, &key(0.0)).unwrap();
        assert!(out.join("demos").exists());
        assert!(out.join(COLLECTION_FILE).exists(), "the key is recorded from now on");
    }
}
