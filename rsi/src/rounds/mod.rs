//! The RSI loop (paper Algorithm alg:evolution, sec. 3.3): round after round, roll the
//! current policy out under the monitor with Collaborative Error Correction, attribute
//! the final failures and find the weak cells, collect new validated demonstrations
//! under `p_{k+1}`, accumulate (eq. data_update: `D_{k+1} = D_k + D_k^roll + D_k^new`,
//! each episode once, only successful episodes train), annotate advantages with a value
//! model, train from the previous checkpoint (policy and value model both continue from
//! the previous round's, for fewer epochs than R0's), and evaluate policy-only on resets the
//! collection never uses. The static baseline (`--static`) starts from the same R0 and
//! spends matched cumulative budgets on new `p_0` demonstrations only.
//!
//! Layout under `--out`: `r0/` (shared), then `adaptive/rK/` or `static/rK/`, each stage
//! a folder with its manifest ([`stage`]); `report.{md,json,png}` at the top.

pub mod keys;
pub mod rollouts;
pub mod stage;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use motion::demo::DemoGenerator;
use record::evaluation::EvaluationReport;
use serde::{Deserialize, Serialize};
use sim_twin::{ArmKind, Scene, Station};

use crate::attribution::distribution::CollectionDistribution;
use crate::attribution::grid::{GridSettings, SubjectGrid, grids};
use crate::collect::run::{CollectOptions, collect};
use crate::eval::rollout::{ChunkSource, InProcess, RolloutOptions};
use crate::eval::{EvalOptions, evaluate};
use crate::monitored::MonitoredOptions;
use keys::{BaseKey, DemosKey, EvalKey, NetKey, PolicyKey, RolloutsKey, ValueKey};
use learner::advantage::Threshold;
use learner::annotate::{AnnotateOptions, annotate};
use learner::checkpoint::ModelKind;
use learner::model::BuiltinPolicy;
use learner::train::{TrainOptions, train};
use stage::{OtherBuilds, Outcome, digest, stage};

/// The additions of one round, per subtask (table si-tab:data_schedule).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Quota {
    /// Newly generated validated demonstrations (`D_k^new`; R0's initial ones).
    pub new_demos: usize,
    /// Retained rollout-derived episodes (`D_k^roll`).
    pub retained: usize,
}

/// The paper's schedule: R0 50 + 0, R1 100 + 50, R2 100 + 100 (cumulative 50 / 200 / 400).
pub const PAPER_SCHEDULE: [Quota; 3] = [
    Quota { new_demos: 50, retained: 0 },
    Quota { new_demos: 100, retained: 50 },
    Quota { new_demos: 100, retained: 100 },
];

/// The paper's schedule divided by `divisor` (at least one of each).
pub fn scaled_schedule(divisor: usize) -> Vec<Quota> {
    PAPER_SCHEDULE
        .iter()
        .map(|q| Quota {
            new_demos: q.new_demos.div_ceil(divisor.max(1)).max(1),
            retained: if q.retained == 0 { 0 } else { q.retained.div_ceil(divisor.max(1)).max(1) },
        })
        .collect()
}

/// Which arm of the comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Collection {
    /// Rollouts, corrections and the adapted distribution.
    Adaptive,
    /// New `p_0` demonstrations only, matched cumulative budgets.
    Static,
}

/// Everything the loop needs.
#[derive(Clone, Debug)]
pub struct RsiOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Arm model.
    pub arm: ArmKind,
    /// A lab's station (mounts, table, home pose, joint limits; its arm model is `arm`'s);
    /// none: the default layout of `arm`.
    pub station: Option<Station>,
    /// Rounds after R0.
    pub rounds: usize,
    /// Adaptive or static.
    pub collection: Collection,
    /// Per-round additions, R0 first (at least `rounds + 1` entries).
    pub schedule: Vec<Quota>,
    /// Master seed (collection, rollouts, training; evaluation uses its own stream).
    pub seed: u64,
    /// Worker threads.
    pub threads: usize,
    /// Recorded camera side, px.
    pub image_size: usize,
    /// Monitored rollouts per subtask and round, as a multiple of the retained quota.
    pub rollout_factor: usize,
    /// Mixture weight alpha of eq. collection_distribution.
    pub alpha: f64,
    /// Grid thresholds.
    pub grid: GridSettings,
    /// Monitored rollouts.
    pub monitored: MonitoredOptions,
    /// A judge process (VLM) for attribution; programmatic if none.
    pub judge: Option<String>,
    /// Evaluation episodes per subtask.
    pub eval_episodes: u32,
    /// Evaluation (and rollout) episode limit, s.
    pub max_seconds: f64,
    /// Policy training settings (datasets, out and init are set per round).
    pub train: TrainOptions,
    /// Policy epochs of the rounds after R0, each starting from the previous round's
    /// checkpoint (R0 trains `train.epochs` from scratch).
    pub finetune_epochs: u32,
    /// Value-model epochs of R0 (0: no advantage annotation, every frame positive).
    pub value_epochs: u32,
    /// Value-model epochs of the rounds after R0, each starting from the previous round's
    /// value model.
    pub value_finetune_epochs: u32,
    /// Advantage threshold per task.
    pub threshold: Threshold,
    /// Corrections positive and the policy's frames right before them negative
    /// (`learner::advantage::mark_interventions`), on top of the value model's labels.
    pub intervention_labels: bool,
    /// Stages another build of this program made: redone (the default) or kept.
    pub other_builds: OtherBuilds,
}

/// One round's figures.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RoundResult {
    /// 0 for R0.
    pub round: usize,
    /// Adaptive or static (R0 is shared).
    pub collection: Collection,
    /// Cumulative training episodes per subtask (the budget).
    pub cumulative_per_task: usize,
    /// Datasets trained on.
    pub datasets: Vec<PathBuf>,
    /// The checkpoint.
    pub checkpoint: PathBuf,
    /// Autonomous evaluation.
    pub evaluation: EvaluationReport,
    /// Rollouts of this round (adaptive R1+), per subtask.
    pub rollouts: Vec<rollouts::RolloutTask>,
    /// Cells selected for `p_{k+1}` (adaptive R1+).
    pub selected_cells: usize,
    /// The round's stages that another build made and `--reuse-other-builds` kept, each
    /// with that build: a report with any is not one build's.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub from_other_builds: Vec<String>,
}

/// Everything the loop did.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RsiReport {
    /// Scene id.
    pub scene: String,
    /// Per round, R0 first.
    pub rounds: Vec<RoundResult>,
}

fn relative(p: &Path) -> String {
    p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// What the rounds hand on to each other.
struct Carried {
    /// Every dataset trained on so far (`D_k`), in the order they were made.
    datasets: Vec<PathBuf>,
    /// The previous round's checkpoint and the digest of its evaluation key.
    previous: Option<(PathBuf, String)>,
    /// The previous round's value model and its weights' digest.
    previous_value: Option<(PathBuf, String)>,
    /// The collection distribution of the next demonstrations.
    distribution: CollectionDistribution,
    /// Cumulative training episodes per subtask.
    cumulative: usize,
}

/// One round's context: where it writes, what it was built from, and the stages
/// another build made that it kept.
struct Round<'a> {
    scene: &'a Scene,
    station: &'a Station,
    generator: &'a DemoGenerator,
    options: &'a RsiOptions,
    k: usize,
    dir: PathBuf,
    /// The digest the round's first stage chains from.
    upstream: String,
    progress: &'a dyn Fn(&str, &Outcome),
    from_other_builds: Vec<String>,
}

impl Round<'_> {
    fn told(&mut self, name: String, outcome: Outcome) {
        (self.progress)(&name, &outcome);
        if let Outcome::ReusedFromOtherBuild(b) = &outcome {
            self.from_other_builds.push(match b {
                Some(b) => format!("{name} ({b})"),
                None => format!("{name} (a build that did not record itself)"),
            });
        }
    }

    /// Adaptive rounds: monitored rollouts of the previous checkpoint, their attribution,
    /// the grid and the next collection distribution. Returns the rollouts per subtask
    /// and the cells selected.
    fn rollouts(&mut self, carried: &mut Carried, retained: usize) -> Result<(Vec<rollouts::RolloutTask>, usize)> {
        let (options, k) = (self.options, self.k);
        let (ckpt, _) = carried.previous.as_ref().context("no checkpoint before a rollout round")?;
        let plan = rollouts::RolloutPlan {
            per_task: retained * options.rollout_factor.max(1),
            retain: retained,
            seed: options.seed ^ ((k as u64) << 32),
            round: k as u32,
            image_size: options.image_size,
            monitored: MonitoredOptions {
                rollout: RolloutOptions { max_seconds: options.max_seconds, ..options.monitored.rollout.clone() },
                ..options.monitored.clone()
            },
            judge: options.judge.clone(),
            task: None,
            shard: None,
        };
        let key = RolloutsKey {
            stage: "rollouts",
            up: &self.upstream,
            per_task: plan.per_task,
            retain: plan.retain,
            correction: format!("{:?}", plan.monitored.correction),
            monitor: &plan.monitored.monitor,
            judge: &plan.judge,
            max_seconds: options.max_seconds,
            policy_image: plan.monitored.rollout.image_size,
            replan: plan.monitored.rollout.replan_steps,
            temporal_ensemble: plan.monitored.rollout.temporal_ensemble,
            stand_aside: plan.monitored.stand_aside,
        };
        let sdir = self.dir.join("rollouts");
        let (summary, outcome) = stage(&sdir, &key, options.other_builds, |d| {
            let c = ckpt.clone();
            let make = move || -> Result<Box<dyn ChunkSource>> { Ok(Box::new(InProcess(BuiltinPolicy::load(&c)?))) };
            rollouts::run(self.generator, &make, d, &plan, options.threads, &|| {})
        })?;
        self.told(format!("R{k} monitored rollouts"), outcome);
        let records = rollouts::records(&sdir)?;
        let g: Vec<SubjectGrid> = grids(&records, &crate::attribution::grid::full_ranges(self.scene), &options.grid);
        let selected = g.iter().map(|g| g.selected().count()).sum();
        std::fs::write(sdir.join("grid.json"), serde_json::to_string_pretty(&g)?)?;
        carried.distribution = CollectionDistribution::from_grids(&g, options.alpha);
        std::fs::write(sdir.join("distribution.json"), serde_json::to_string_pretty(&carried.distribution)?)?;
        if summary.tasks.iter().any(|t| t.retained > 0) {
            carried.datasets.push(summary.dataset.clone());
        }
        // A shortfall of retained rollouts is not made up: the budget is what was kept.
        Ok((summary.tasks, selected))
    }

    /// New validated demonstrations under p_{k+1} (p_0 for R0 and the static arm).
    /// Returns the digest the training stages chain from.
    fn demonstrations(&mut self, carried: &mut Carried, new_demos: usize) -> Result<String> {
        let (options, k) = (self.options, self.k);
        let upstream = self.upstream.clone();
        let key = DemosKey {
            stage: "demos",
            up: &upstream,
            n: new_demos,
            distribution: &carried.distribution,
            collection: (k > 0).then_some(options.collection),
        };
        let demos_dir = self.dir.join("demos");
        let static_arm = k > 0 && options.collection == Collection::Static;
        let demo_seed = options.seed ^ ((k as u64) << 40) ^ (u64::from(static_arm) << 48);
        let (accepted, outcome) = stage(&demos_dir, &key, options.other_builds, |d| {
            let c = CollectOptions {
                out: d.join("data"),
                arm: options.arm,
                task: None,
                episodes: new_demos,
                seed: demo_seed,
                attempt_factor: 3,
                threads: options.threads,
                image_size: options.image_size,
                video: false,
                distribution: carried.distribution.clone(),
                round: k as u32,
                repair: true,
                perturb_rad: 0.0,
                shard: None,
                station: Some(self.station.clone()),
            };
            let stop = std::sync::atomic::AtomicBool::new(false);
            let r = collect(self.scene.clone(), &c, &stop)?;
            Ok(r.tasks.iter().map(|t| (t.task.clone(), t.accepted)).collect::<Vec<_>>())
        })?;
        self.told(format!("R{k} demonstrations"), outcome);
        // R0's policy is trained on these alone: a subtask without one would reach the
        // evaluation as an instruction the policy never saw. Said now, not there.
        let none: Vec<&str> = accepted.iter().filter(|(_, n)| *n == 0).map(|(t, _)| t.as_str()).collect();
        if k == 0 && !none.is_empty() {
            bail!(
                "R0 collected no demonstration of {} ({}): the round cannot train a policy for it; raise the \
                 budget (--budget-divisor, --schedule) or check the subtask (embodirsi scene check)",
                none.join(", "),
                demos_dir.join("data/attempts.jsonl").display()
            );
        }
        carried.datasets.push(demos_dir.join("data"));
        Ok(digest(&serde_json::json!([upstream, key, carried.datasets])))
    }

    /// The value model on the accumulated data and, after R0, advantage labels on every
    /// dataset. R0 trains its policy on the demonstrations alone, as Algorithm 1 trains
    /// pi_0 before any round annotates: with no failure yet, the labels only split expert
    /// frames by the value model's noise. Its value model is still trained, since R1's
    /// starts from it. Returns the datasets the policy trains on and the digest its
    /// stage chains from.
    fn value(&mut self, carried: &mut Carried, up: String) -> Result<(Vec<PathBuf>, String)> {
        let (options, k) = (self.options, self.k);
        let label = k > 0;
        let epochs = if k == 0 { options.value_epochs } else { options.value_finetune_epochs.max(1) };
        let init = carried.previous_value.as_ref().map(|(p, _)| p.clone());
        // The grippers' loss weight is the policy's: the value model has no gripper terms,
        // so it neither trains with it nor keys its stage on it.
        let value_train = TrainOptions { gripper_weight: 1.0, ..options.train.clone() };
        let init_weights = carried.previous_value.as_ref().map(|(_, w)| w.clone());
        let key = ValueKey {
            stage: "value",
            up: &up,
            epochs,
            init: init_weights.as_deref(),
            threshold: format!("{:?}", options.threshold),
            interventions: options.intervention_labels,
            net: NetKey::of(&value_train),
            labels: label,
        };
        let vdir = self.dir.join("value");
        let datasets = &carried.datasets;
        let (annotated, outcome) = stage(&vdir, &key, options.other_builds, |d| {
            let ckpt = d.join("ckpt");
            let value = TrainOptions {
                datasets: datasets.clone(),
                out: ckpt.clone(),
                init: init.clone(),
                resume: false,
                epochs,
                kind: ModelKind::Value,
                ..value_train.clone()
            };
            train(&value)?;
            let mut out = Vec::new();
            // R0 keeps its demonstrations as they are (see `label`).
            for (i, ds) in datasets.iter().enumerate().filter(|_| label) {
                let target = d.join(format!("annotated-{i}-{}", relative(ds.parent().unwrap_or(ds))));
                annotate(&AnnotateOptions {
                    dataset: ds.clone(),
                    value: ckpt.clone(),
                    out: target.clone(),
                    lookahead: 50,
                    threshold: options.threshold,
                    interventions: options.intervention_labels,
                })?;
                out.push(target);
            }
            Ok(out)
        })?;
        self.told(format!("R{k} value model{}", if label { " and advantage labels" } else { "" }), outcome);
        let key_digest = digest(&key);
        let value_ckpt = vdir.join("ckpt");
        carried.previous_value = Some((value_ckpt.clone(), stage::file_digest(&value_ckpt.join("model.safetensors"))?));
        let train_on = if label { annotated } else { carried.datasets.clone() };
        Ok((train_on, key_digest))
    }

    /// The policy, from the previous round's checkpoint after R0. Returns the checkpoint
    /// and its weights' digest.
    fn policy(&mut self, carried: &Carried, train_on: &[PathBuf], up: &str) -> Result<(PathBuf, String)> {
        let (options, k) = (self.options, self.k);
        let epochs = if k == 0 { options.train.epochs } else { options.finetune_epochs.max(1) };
        let key = PolicyKey { stage: "policy", up, epochs, net: NetKey::of(&options.train) };
        let pdir = self.dir.join("policy");
        let init = carried.previous.as_ref().map(|(p, _)| p.clone());
        let ((_, weights), outcome) = stage(&pdir, &key, options.other_builds, |d| {
            let t = TrainOptions {
                datasets: train_on.to_vec(),
                out: d.join("ckpt"),
                init: init.clone(),
                resume: false,
                kind: ModelKind::Policy,
                epochs,
                seed: options.train.seed ^ k as u64,
                ..options.train.clone()
            };
            let r = train(&t)?;
            let weights = stage::file_digest(&d.join("ckpt").join("model.safetensors"))?;
            Ok((r.last_loss, weights))
        })?;
        self.told(format!("R{k} policy"), outcome);
        Ok((pdir.join("ckpt"), weights))
    }

    /// Policy-only evaluation on resets the collection never uses. Returns the report
    /// and the digest of its key (what the next round chains from).
    fn evaluation(&mut self, ckpt: &Path, weights: &str) -> Result<(EvaluationReport, String)> {
        let (options, k) = (self.options, self.k);
        let rollout = RolloutOptions { max_seconds: options.max_seconds, ..options.monitored.rollout.clone() };
        let key = EvalKey::new(weights, options.eval_episodes, options.max_seconds, &options.monitored.rollout);
        let (scene, station) = (self.scene, self.station);
        let (evaluation, outcome) = stage(&self.dir.join("eval"), &key, options.other_builds, |d| {
            let eval = EvalOptions {
                tasks: Vec::new(),
                episodes: options.eval_episodes,
                seed: options.seed,
                threads: options.threads,
                rollout,
                shard: None,
                watch: options.monitored.watch.clone(),
            };
            let c = ckpt.to_path_buf();
            let make = move || -> Result<Box<dyn ChunkSource>> { Ok(Box::new(InProcess(BuiltinPolicy::load(&c)?))) };
            let r = evaluate(scene, station, &format!("R{k}"), &eval, &make, &|_| {})?;
            crate::eval::write_views(&r, scene, d)?;
            Ok(r)
        })?;
        self.told(format!("R{k} evaluation"), outcome);
        Ok((evaluation, digest(&key)))
    }
}

/// Runs the loop with `progress(stage, outcome)` told of each stage.
pub fn run(scene: &Scene, options: &RsiOptions, progress: &dyn Fn(&str, &Outcome)) -> Result<RsiReport> {
    if options.schedule.len() < options.rounds + 1 {
        bail!("the schedule has {} rounds, {} asked for", options.schedule.len(), options.rounds + 1);
    }
    let station = match &options.station {
        Some(s) if s.kind != options.arm => {
            bail!("the station's arms are {:?}, the run's {:?}: name one model", s.kind.name(), options.arm.name())
        }
        Some(s) => s.clone(),
        None => Station::new(options.arm)?,
    };
    let settings = control::LoopConfig::default().validate().context("loop configuration")?;
    let generator = DemoGenerator::for_task(scene.clone(), station.clone(), settings, None)?;
    // Keys name datasets by path: one spelling of the folder (`target/rsi`,
    // `./target/rsi`, a symlink) keeps them valid.
    std::fs::create_dir_all(&options.out).with_context(|| format!("--out {}", options.out.display()))?;
    let out = std::fs::canonicalize(&options.out).with_context(|| format!("--out {}", options.out.display()))?;
    let options = &RsiOptions { out, ..options.clone() };
    let arm_dir = options.out.join(match options.collection {
        Collection::Adaptive => "adaptive",
        Collection::Static => "static",
    });
    let mut carried = Carried {
        datasets: Vec::new(),
        previous: None,
        previous_value: None,
        distribution: CollectionDistribution::base(),
        cumulative: 0,
    };
    let base_key = BaseKey {
        scene: &scene.spec.name,
        arm: format!("{:?}", options.arm),
        station: keys::station_key(&station)?,
        seed: options.seed,
        image_size: options.image_size,
        physics: sim_twin::PHYSICS_REVISION,
    };
    let mut results = Vec::new();
    for k in 0..=options.rounds {
        let mut round = Round {
            scene,
            station: &station,
            generator: &generator,
            options,
            k,
            dir: if k == 0 { options.out.join("r0") } else { arm_dir.join(format!("r{k}")) },
            upstream: carried.previous.as_ref().map_or_else(|| digest(&base_key), |(_, d)| d.clone()),
            progress,
            from_other_builds: Vec::new(),
        };
        results.push(run_round(&mut round, &mut carried, options.schedule[k])?);
    }
    Ok(RsiReport { scene: scene.spec.name.clone(), rounds: results })
}

/// One round's stages in order (paper Algorithm alg:evolution).
fn run_round(round: &mut Round<'_>, carried: &mut Carried, quota: Quota) -> Result<RoundResult> {
    let (options, k) = (round.options, round.k);
    let (mut rollout_tasks, mut selected) = (Vec::new(), 0);
    let mut new_demos = quota.new_demos;
    if k > 0 && options.collection == Collection::Adaptive {
        (rollout_tasks, selected) = round.rollouts(carried, quota.retained)?;
    } else if k > 0 {
        // The static baseline: the same cumulative budget, all new p_0 demonstrations.
        new_demos = quota.new_demos + quota.retained;
        carried.distribution = CollectionDistribution::base();
    }
    let mut up = round.demonstrations(carried, new_demos)?;
    carried.cumulative += quota.new_demos + quota.retained;
    let mut train_on = carried.datasets.clone();
    if options.value_epochs > 0 {
        (train_on, up) = round.value(carried, up)?;
    }
    let (ckpt, weights) = round.policy(carried, &train_on, &up)?;
    let (evaluation, eval_digest) = round.evaluation(&ckpt, &weights)?;
    carried.previous = Some((ckpt.clone(), eval_digest));
    Ok(RoundResult {
        round: k,
        collection: if k == 0 { Collection::Adaptive } else { options.collection },
        cumulative_per_task: carried.cumulative,
        datasets: train_on,
        checkpoint: ckpt,
        evaluation,
        rollouts: rollout_tasks,
        selected_cells: selected,
        from_other_builds: std::mem::take(&mut round.from_other_builds),
    })
}
