//! The typed skill library (paper, appendix "Supervisor scheduling and output
//! validation"): each skill is a record of its inputs (the upstream skills whose outputs
//! it reads), its required outputs with the validator of each, and its execution
//! backend. The workflow is the dependency graph of these records; the order below is
//! a topological one.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::artifact::Artifact;
use crate::error::{Error, Result};
use crate::spec::WorkflowSpec;

/// The kinds of skill of the scene-to-policy workflow, in dependency order within a
/// round (R0 has scene, motion, train and eval; every later round rollouts, attribute,
/// motion, data, value, annotate, train and eval; the static baseline's rounds motion,
/// data, value, annotate, train and eval), and the comparison after the last round.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum SkillKind {
    /// The scene compiles and every subtask makes demonstrations (`scene check`).
    Scene,
    /// The task and reset-group configuration as the planner compiles it, with the arm
    /// of each subtask (`scene config`).
    Config,
    /// Grasp candidates of each subtask's source object, screened for reach and
    /// clearance (`scene grasps`).
    Grasp,
    /// Each camera's view of the scene with its settings (`scene capture`).
    Capture,
    /// Monitored rollouts of the previous round's policy with Collaborative Error
    /// Correction (`rollouts`): the kept episodes and every rollout's record.
    Rollouts,
    /// Failure attribution, the grid and the next collection distribution (`attribute`).
    Attribute,
    /// Validated expert demonstrations (`collect`): a LeRobot v3.0 dataset.
    Motion,
    /// The accumulated dataset (paper eq. data_update: `D_{k+1} = D_k + D_k^roll +
    /// D_k^new`, `dataset merge`).
    Data,
    /// The value model on the accumulated data (`train --value`).
    Value,
    /// The accumulated data with advantage labels from the value model (`annotate`).
    Annotate,
    /// A policy trained on the data: a checkpoint.
    Train,
    /// Autonomous evaluation of the policy in the twin: a report.
    Eval,
    /// Every round's evaluation side by side (and the static baseline's against the
    /// adaptive arm's at matched budgets): the paper's tables and plot
    /// (`report rounds`).
    Compare,
}

impl SkillKind {
    /// Every kind, in dependency order.
    pub const ALL: [SkillKind; 13] = [
        SkillKind::Scene,
        SkillKind::Config,
        SkillKind::Grasp,
        SkillKind::Capture,
        SkillKind::Rollouts,
        SkillKind::Attribute,
        SkillKind::Motion,
        SkillKind::Data,
        SkillKind::Value,
        SkillKind::Annotate,
        SkillKind::Train,
        SkillKind::Eval,
        SkillKind::Compare,
    ];

    /// The kind's name (as in `workflow.toml`, the CLI and the MCP tools).
    pub fn name(self) -> &'static str {
        match self {
            SkillKind::Scene => "scene",
            SkillKind::Config => "config",
            SkillKind::Grasp => "grasp",
            SkillKind::Capture => "capture",
            SkillKind::Rollouts => "rollouts",
            SkillKind::Attribute => "attribute",
            SkillKind::Motion => "motion",
            SkillKind::Data => "data",
            SkillKind::Value => "value",
            SkillKind::Annotate => "annotate",
            SkillKind::Train => "train",
            SkillKind::Eval => "eval",
            SkillKind::Compare => "compare",
        }
    }
}

impl std::fmt::Display for SkillKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which collection a round's skills follow: the RSI loop's (rollouts, attribution and
/// the adapted distribution; R0's skills, which both arms share, count as its) or the
/// paper's static baseline (the same budget as new demonstrations from `p_0`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Arm {
    /// R0 and the RSI loop's rounds.
    Adaptive,
    /// The static baseline's rounds (`static/rK/...`).
    Static,
}

/// One skill of a workflow: a kind in a round of an arm. Its name is the kind's for R0
/// (`train`), `rK/kind` for the RSI loop's rounds (`r1/train`), `static/rK/kind` for the
/// static baseline's and `compare` for the comparison; the name is also its folder in
/// the run. The order is the workflow's dependency order: by round, then arm, then kind
/// (the comparison last).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SkillId {
    /// 0 for R0; [`SkillId::COMPARE`]'s is `u32::MAX`, after every round.
    pub round: u32,
    /// Adaptive (R0's skills too) or static.
    pub arm: Arm,
    /// What it does.
    pub kind: SkillKind,
}

impl SkillId {
    /// The comparison of every round's evaluation, after the last round.
    pub const COMPARE: SkillId = SkillId { round: u32::MAX, arm: Arm::Adaptive, kind: SkillKind::Compare };

    /// A skill of R0.
    pub const fn r0(kind: SkillKind) -> SkillId {
        SkillId { round: 0, arm: Arm::Adaptive, kind }
    }

    /// A skill of the RSI loop's round `round` (R0's for 0).
    pub const fn of(round: u32, kind: SkillKind) -> SkillId {
        SkillId { round, arm: Arm::Adaptive, kind }
    }

    /// A skill of the static baseline's round `round` (R0's, which it shares, for 0).
    pub const fn baseline(round: u32, kind: SkillKind) -> SkillId {
        let arm = if round == 0 { Arm::Adaptive } else { Arm::Static };
        SkillId { round, arm, kind }
    }

    /// The same skill in `arm` (R0's and the comparison stay as they are).
    pub const fn in_arm(self, arm: Arm) -> SkillId {
        match (self.round, self.kind) {
            (0, _) | (_, SkillKind::Compare) => self,
            (round, kind) => SkillId { round, arm, kind },
        }
    }

    /// `train`, `r1/train`, `static/r1/train`, `compare`.
    pub fn name(&self) -> String {
        match (self.round, self.arm, self.kind) {
            (_, _, SkillKind::Compare) => self.kind.name().to_string(),
            (0, _, kind) => kind.name().to_string(),
            (k, Arm::Adaptive, kind) => format!("r{k}/{kind}"),
            (k, Arm::Static, kind) => format!("static/r{k}/{kind}"),
        }
    }

    /// A skill by name, or [`Error::UnknownSkill`] naming the kinds there are (whether
    /// the workflow has it is [`crate::Supervisor::skill`]'s question).
    pub fn parse(name: &str) -> Result<SkillId> {
        let unknown = || Error::UnknownSkill {
            name: name.into(),
            known: SkillKind::ALL.iter().map(|k| k.name().to_string()).collect(),
        };
        if name == SkillKind::Compare.name() {
            return Ok(SkillId::COMPARE);
        }
        let (arm, rest) = match name.strip_prefix("static/") {
            Some(rest) => (Arm::Static, rest),
            None => (Arm::Adaptive, name),
        };
        let (round, kind) = match rest.split_once('/') {
            Some((r, kind)) => {
                let k: u32 = r.strip_prefix('r').and_then(|n| n.parse().ok()).ok_or_else(unknown)?;
                if k == 0 || k == u32::MAX {
                    return Err(unknown());
                }
                (k, kind)
            }
            None if arm == Arm::Adaptive => (0, rest),
            None => return Err(unknown()),
        };
        let kind = SkillKind::ALL.into_iter().find(|k| k.name() == kind).ok_or_else(unknown)?;
        // The scene's preparation is R0's; the static baseline has no rollouts or
        // attribution; the comparison no round.
        let of_r0 = matches!(kind, SkillKind::Scene | SkillKind::Config | SkillKind::Grasp | SkillKind::Capture);
        let static_has = !of_r0 && !matches!(kind, SkillKind::Rollouts | SkillKind::Attribute);
        if kind == SkillKind::Compare || (round > 0 && of_r0) || (arm == Arm::Static && !static_has) {
            return Err(unknown());
        }
        Ok(SkillId { round, arm, kind })
    }

    /// The folder of the run that holds the skill's outputs.
    pub fn dir(&self, run: &Path) -> PathBuf {
        run.join(self.name())
    }
}

impl std::fmt::Display for SkillId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

impl Serialize for SkillId {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.name())
    }
}

impl<'de> Deserialize<'de> for SkillId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        SkillId::parse(&name).map_err(serde::de::Error::custom)
    }
}

impl schemars::JsonSchema for SkillId {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "SkillId".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "description": "A skill: scene, config, grasp, capture, motion, train or eval of R0; rK/KIND of round K (rollouts, attribute, motion, data, value, annotate, train, eval); static/rK/KIND of the static baseline's round K (motion, data, value, annotate, train, eval); or compare"
        })
    }
}

/// One required output of a skill.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    /// Where it is written.
    pub path: PathBuf,
    /// What it must be (its validator).
    pub artifact: Artifact,
}

/// How a skill's job runs. Every backend runs as a child process of its own with a log,
/// a heartbeat and an exit status ([`crate::job`]).
#[derive(Clone, Debug, PartialEq)]
pub enum Backend {
    /// A subcommand of this program (`embodirsi collect`, `train`, ...).
    Builtin,
    /// A lab's own command (an openpi or LeRobot training script).
    External,
    /// A policy server the job starts, then evaluates through, then stops.
    PolicyServer,
    /// The skill's command as shards on a Ray cluster, merged into its output.
    Ray,
}

/// A skill as the workflow runs it: its record and its job's command.
#[derive(Clone, Debug, PartialEq)]
pub struct Skill {
    /// Which skill.
    pub id: SkillId,
    /// The skills whose outputs it reads.
    pub needs: Vec<SkillId>,
    /// Its required outputs.
    pub outputs: Vec<Output>,
    /// How it runs.
    pub backend: Backend,
    /// The job's argv. [`PROGRAM`] stands for this program; `{port}` for the policy
    /// server's port.
    pub argv: Vec<String>,
    /// With [`Backend::PolicyServer`]: the server's argv.
    pub server: Option<Vec<String>>,
}

/// Placeholder for this program's path in a skill's argv.
pub const PROGRAM: &str = "{embodirsi}";
/// Placeholder for the job's own folder in a skill's argv (the shards of a sharded job
/// live there, so that a redone skill never reuses another job's).
pub const JOB_DIR: &str = "{job_dir}";

/// The demonstrations `motion` of round `round` writes.
pub fn dataset_dir(run: &Path, round: u32) -> PathBuf {
    dataset_dir_in(run, SkillId::of(round, SkillKind::Motion))
}

fn dataset_dir_in(run: &Path, motion: SkillId) -> PathBuf {
    motion.dir(run).join("demos")
}

/// The data of round `round`: R0's demonstrations, later the accumulated data (what the
/// next round accumulates onto).
pub fn training_data(run: &Path, round: u32) -> PathBuf {
    training_data_in(run, round, Arm::Adaptive)
}

fn training_data_in(run: &Path, round: u32, arm: Arm) -> PathBuf {
    match round {
        0 => dataset_dir(run, 0),
        k => SkillId::of(k, SkillKind::Data).in_arm(arm).dir(run).join("merged"),
    }
}

/// The value model `value` of round `round` writes.
pub fn value_dir(run: &Path, round: u32) -> PathBuf {
    value_dir_in(run, SkillId::of(round, SkillKind::Value))
}

fn value_dir_in(run: &Path, value: SkillId) -> PathBuf {
    value.dir(run).join("model")
}

/// The labelled copy `annotate` of round `round` writes.
pub fn annotated_dir(run: &Path, round: u32) -> PathBuf {
    SkillId::of(round, SkillKind::Annotate).dir(run).join("data")
}

/// What round `round`'s policy of `arm` trains on, and the skill that makes it: the
/// labelled copy when the rounds train a value model, the data itself otherwise.
fn policy_data(spec: &WorkflowSpec, run: &Path, round: u32, arm: Arm) -> (PathBuf, SkillId) {
    match round {
        0 => (dataset_dir(run, 0), SkillId::r0(SkillKind::Motion)),
        k if spec.round.value_epochs > 0 => {
            let annotate = SkillId::of(k, SkillKind::Annotate).in_arm(arm);
            (annotate.dir(run).join("data"), annotate)
        }
        k => (training_data_in(run, k, arm), SkillId::of(k, SkillKind::Data).in_arm(arm)),
    }
}

/// The checkpoint folder `train` of round `round` writes.
pub fn checkpoint_dir(run: &Path, round: u32) -> PathBuf {
    checkpoint_dir_in(run, SkillId::of(round, SkillKind::Train))
}

fn checkpoint_dir_in(run: &Path, train: SkillId) -> PathBuf {
    train.dir(run).join("policy")
}

/// The report `eval` of round `round` writes.
pub fn report_path(run: &Path, round: u32) -> PathBuf {
    report_path_in(run, SkillId::of(round, SkillKind::Eval))
}

/// The report the evaluation `eval` (of either arm) writes.
pub fn report_path_in(run: &Path, eval: SkillId) -> PathBuf {
    eval.dir(run).join("report.json")
}

/// The scene check's report `scene` writes.
pub fn scene_check_path(run: &Path) -> PathBuf {
    SkillId::r0(SkillKind::Scene).dir(run).join("check.json")
}

/// The record `kind` (config or grasp) writes.
fn scene_record_path(run: &Path, kind: SkillKind) -> PathBuf {
    SkillId::r0(kind).dir(run).join(format!("{kind}.json"))
}

/// An argv from anything that displays (flags, numbers, paths as `.display()`).
macro_rules! argv {
    ($($arg:expr),* $(,)?) => { vec![$($arg.to_string()),*] };
}

/// What every skill's argv shares.
struct Common<'a> {
    spec: &'a WorkflowSpec,
    run: &'a Path,
    tasks: Vec<String>,
    /// `--task T` when the workflow has one subtask.
    task_args: Vec<String>,
    /// `--threads N` when the spec sets it.
    threads: Vec<String>,
    /// `--arm A` or `--station FILE` when the spec sets one.
    station: Vec<String>,
    /// The arm model's name, for the trainer's forward kinematics of the tools.
    arm: String,
    /// The first subtask's instruction: an external checkpoint's probe prompt.
    prompt: String,
}

impl Common<'_> {
    fn skill(&self, id: SkillId, needs: Vec<SkillId>, path: PathBuf, artifact: Artifact, argv: Vec<String>) -> Skill {
        Skill { id, needs, outputs: vec![Output { path, artifact }], backend: Backend::Builtin, argv, server: None }
    }

    /// A policy argument for `checkpoint`: the folder itself, or a server that the job
    /// starts with `[eval] policy_server`.
    fn policy(&self, checkpoint: &Path) -> (String, Option<Vec<String>>, Backend) {
        match &self.spec.eval.policy_server {
            Some(template) => {
                let fill = |a: &String| a.replace("{checkpoint}", &checkpoint.display().to_string());
                ("ws://127.0.0.1:{port}".to_string(), Some(template.iter().map(fill).collect()), Backend::PolicyServer)
            }
            None => (checkpoint.display().to_string(), None, Backend::Builtin),
        }
    }

    /// The demonstrations of round `round` of `arm`: p_0 for R0 and the static
    /// baseline, the adapted distribution after R0 in the RSI loop.
    fn motion(&self, round: u32, arm: Arm, episodes: u32) -> Skill {
        let (spec, run) = (self.spec, self.run);
        let id = SkillId::of(round, SkillKind::Motion).in_arm(arm);
        let mut argv = argv![PROGRAM, "collect", "--scene", spec.scene];
        argv.extend(self.task_args.iter().cloned());
        argv.extend(argv!["--episodes", episodes, "--image-size", spec.motion.image_size]);
        argv.extend(argv!["--out", dataset_dir_in(run, id).display()]);
        argv.extend(self.station.iter().cloned());
        // Each round's resets (and so its episodes' ids) are its own, and each arm's (as
        // `embodirsi rsi --static` draws them).
        let arm_bit = u64::from(id.arm == Arm::Static) << 48;
        argv.extend(argv!["--seed", spec.seed ^ (u64::from(round) << 40) ^ arm_bit]);
        let mut needs = vec![SkillId::r0(SkillKind::Scene)];
        match id.arm {
            // R0's demonstrations wait for the scene's preparation.
            _ if round == 0 => needs.extend([SkillKind::Config, SkillKind::Grasp, SkillKind::Capture].map(SkillId::r0)),
            Arm::Adaptive => {
                let attribute = SkillId::of(round, SkillKind::Attribute);
                argv.extend(argv!["--round", round, "--distribution", attribute.dir(run).join(DISTRIBUTION).display()]);
                needs = vec![attribute];
            }
            Arm::Static => argv.extend(argv!["--round", round]),
        }
        argv.extend(self.threads.iter().cloned());
        let artifact = Artifact::Dataset { episodes: u64::from(episodes) * self.tasks.len() as u64 };
        self.skill(id, needs, dataset_dir_in(run, id), artifact, argv)
    }

    fn train(&self, round: u32, arm: Arm, epochs: u32) -> Skill {
        let (spec, run) = (self.spec, self.run);
        let id = SkillId::of(round, SkillKind::Train).in_arm(arm);
        let ((data, data_skill), checkpoint) = (policy_data(spec, run, round, arm), checkpoint_dir_in(run, id));
        // The paper's rounds continue from the previous round's policy (of the same arm;
        // both arms' first rounds from R0's).
        let previous = (round > 0).then(|| SkillId::of(round - 1, SkillKind::Train).in_arm(arm));
        let t = &spec.train;
        match &t.command {
            Some(template) => {
                let fill = |a: &String| {
                    a.replace("{dataset}", &data.display().to_string())
                        .replace("{out}", &checkpoint.display().to_string())
                        .replace("{epochs}", &epochs.to_string())
                        .replace("{seed}", &spec.seed.to_string())
                };
                let mut trainer: Vec<String> = template.iter().map(fill).collect();
                let mut needs = vec![data_skill];
                if let Some(previous) = previous.filter(|_| !t.init_args.is_empty()) {
                    let init = checkpoint_dir_in(run, previous).display().to_string();
                    trainer.extend(t.init_args.iter().map(|a| fill(a).replace("{init}", &init)));
                    needs.push(previous);
                }
                // The job trains, then probes what it wrote: served as `eval` will serve
                // it, or loaded as the built-in policy without a server.
                let record = crate::probe::record_path(&checkpoint);
                let mut argv = argv![PROGRAM, "workflow", "external-train", "--checkpoint", checkpoint.display()];
                argv.extend(argv!["--record", record.display(), "--prompt", self.prompt]);
                if let Some(server) = &spec.eval.policy_server {
                    argv.extend(argv!["--server", serde_json::to_string(server).unwrap_or_default()]);
                }
                argv.push("--".into());
                argv.extend(trainer);
                let skill = self.skill(id, needs, checkpoint, Artifact::ExternalCheckpoint, argv);
                Skill { backend: Backend::External, ..skill }
            }
            None => {
                let mut argv = argv![PROGRAM, "train", "--dataset", data.display(), "--out", checkpoint.display()];
                argv.extend(argv!["--epochs", epochs, "--image-size", t.image_size, "--seed", spec.seed]);
                argv.extend(argv!["--arm", self.arm]);
                let mut needs = vec![data_skill];
                if let Some(previous) = previous {
                    argv.extend(argv!["--init", checkpoint_dir_in(run, previous).display()]);
                    needs.push(previous);
                }
                argv.extend(t.args.iter().cloned());
                let artifact = Artifact::Checkpoint { epochs, tasks: self.tasks.len() };
                self.skill(id, needs, checkpoint, artifact, argv)
            }
        }
    }

    fn eval(&self, round: u32, arm: Arm) -> Skill {
        let (spec, run) = (self.spec, self.run);
        let e = &spec.eval;
        let id = SkillId::of(round, SkillKind::Eval).in_arm(arm);
        let train = SkillId::of(round, SkillKind::Train).in_arm(arm);
        let (policy, server, backend) = self.policy(&checkpoint_dir_in(run, train));
        let mut argv = argv![PROGRAM, "eval", "--scene", spec.scene, "--policy", policy];
        argv.extend(self.task_args.iter().cloned());
        argv.extend(argv!["--episodes", e.episodes, "--max-seconds", e.max_seconds, "--image-size", e.image_size]);
        // Every round of both arms is evaluated on the same resets: its figures pair with
        // R0's and the other arm's.
        argv.extend(argv!["--out", id.dir(run).display(), "--seed", spec.seed]);
        argv.extend(self.threads.iter().cloned());
        argv.extend(self.station.iter().cloned());
        argv.extend(spec.live_args());
        argv.extend(e.args.iter().cloned());
        let artifact = Artifact::Report { tasks: self.tasks.clone(), episodes: e.episodes };
        Skill { backend, server, ..self.skill(id, vec![train], report_path_in(run, id), artifact, argv) }
    }

    /// Round `k`'s rollouts (of round `k - 1`'s policy) and attribution.
    fn round_skills(&self, k: u32) -> [Skill; 2] {
        let (spec, run, r) = (self.spec, self.run, &self.spec.round);
        let budget = r.budget(k);
        let rollouts = SkillId::of(k, SkillKind::Rollouts);
        let (policy, server, backend) = self.policy(&checkpoint_dir(run, k - 1));
        let mut argv = argv![PROGRAM, "rollouts", "--scene", spec.scene, "--policy", policy];
        argv.extend(self.task_args.iter().cloned());
        argv.extend(argv!["--per-task", budget.rollouts, "--retain", budget.retain, "--round", k]);
        argv.extend(argv!["--seed", spec.seed ^ (u64::from(k) << 32), "--max-seconds", r.max_seconds]);
        // The policy sees what `eval` shows it; the kept episodes are the size of the
        // demonstrations they are merged with.
        argv.extend(argv!["--image-size", spec.eval.image_size, "--record-image-size", spec.motion.image_size]);
        argv.extend(argv!["--out", rollouts.dir(run).display()]);
        argv.extend(self.threads.iter().cloned());
        argv.extend(self.station.iter().cloned());
        argv.extend(spec.live_args());
        argv.extend(r.rollout_args.iter().cloned());
        let artifact = Artifact::Rollouts {
            tasks: self.tasks.clone(),
            per_task: budget.rollouts,
            image_size: spec.motion.image_size,
        };
        let needs = vec![SkillId::of(k - 1, SkillKind::Train)];
        let rollout_skill = Skill { backend, server, ..self.skill(rollouts, needs, rollouts.dir(run), artifact, argv) };

        let attribute = SkillId::of(k, SkillKind::Attribute);
        let mut argv = argv![PROGRAM, "attribute", "--scene", spec.scene, "--rollouts", rollouts.dir(run).display()];
        argv.extend(argv!["--alpha", r.alpha, "--out", attribute.dir(run).display()]);
        argv.extend(r.attribute_args.iter().cloned());
        let attribute_skill =
            self.skill(attribute, vec![rollouts], attribute.dir(run).join(DISTRIBUTION), Artifact::Distribution, argv);
        [rollout_skill, attribute_skill]
    }

    /// Round `k`'s accumulated data in `arm` (paper eq. data_update): the previous
    /// round's data, the kept rollouts (adaptive only) and the round's demonstrations.
    fn data(&self, k: u32, arm: Arm) -> Skill {
        let run = self.run;
        let data = SkillId::of(k, SkillKind::Data).in_arm(arm);
        let motion = SkillId::of(k, SkillKind::Motion).in_arm(arm);
        let previous =
            if k == 1 { SkillId::r0(SkillKind::Motion) } else { SkillId::of(k - 1, SkillKind::Data).in_arm(arm) };
        let mut inputs = vec![training_data_in(run, k - 1, arm)];
        let mut needs = vec![previous];
        if arm == Arm::Adaptive {
            let rollouts = SkillId::of(k, SkillKind::Rollouts);
            inputs.push(rollouts.dir(run).join("data"));
            needs.push(rollouts);
        }
        inputs.push(dataset_dir_in(run, motion));
        needs.push(motion);
        let out = training_data_in(run, k, arm);
        let mut argv = argv![PROGRAM, "dataset", "merge", "--out", out.display()];
        argv.extend(inputs.iter().map(|p| p.display().to_string()));
        self.skill(data, needs, out, Artifact::Accumulated { inputs }, argv)
    }

    /// Round `k`'s value model and the labelled copy of its data, in `arm`.
    fn value_skills(&self, k: u32, arm: Arm) -> [Skill; 2] {
        let (spec, run, r) = (self.spec, self.run, &self.spec.round);
        let data_skill = SkillId::of(k, SkillKind::Data).in_arm(arm);
        let id = SkillId::of(k, SkillKind::Value).in_arm(arm);
        let (data, model) = (training_data_in(run, k, arm), value_dir_in(run, id));
        let mut argv = argv![PROGRAM, "train", "--value", "--dataset", data.display(), "--out", model.display()];
        argv.extend(argv!["--epochs", r.value_epochs, "--image-size", spec.train.image_size, "--seed", spec.seed]);
        let mut needs = vec![data_skill];
        if k > 1 {
            // As the policy, each round's value model continues from the previous one's.
            let previous = SkillId::of(k - 1, SkillKind::Value).in_arm(arm);
            argv.extend(argv!["--init", value_dir_in(run, previous).display()]);
            needs.push(previous);
        }
        let artifact = Artifact::ValueModel { epochs: r.value_epochs, tasks: self.tasks.len() };
        let value = self.skill(id, needs, model.clone(), artifact, argv);

        let annotate = SkillId::of(k, SkillKind::Annotate).in_arm(arm);
        let out = annotate.dir(run).join("data");
        let mut argv = argv![PROGRAM, "annotate", "--dataset", data.display(), "--value", model.display()];
        argv.extend(argv!["--out", out.display()]);
        argv.extend(r.annotate_args.iter().cloned());
        [value, self.skill(annotate, vec![data_skill, id], out, Artifact::Annotated { source: data }, argv)]
    }

    /// Every round's evaluation of both arms in the paper's tables and plot, with the
    /// cumulative demonstrations per subtask of each round.
    fn compare(&self, evals: &[SkillId]) -> Skill {
        let (spec, run) = (self.spec, self.run);
        let id = SkillId::COMPARE;
        // Cumulative per subtask: R0's demonstrations, then each round's new and kept ones.
        let added = |k: u32| spec.round.budget(k).episodes + spec.round.budget(k).retain;
        let budget = |k: u32| spec.motion.episodes + (1..=k).map(added).sum::<u32>();
        let budgets: Vec<String> = (0..=spec.rounds).map(|k| budget(k).to_string()).collect();
        let mut argv =
            argv![PROGRAM, "report", "rounds", "--out", id.dir(run).display(), "--budgets", budgets.join(",")];
        let report = |e: &SkillId| report_path_in(run, *e).display().to_string();
        argv.extend(evals.iter().filter(|e| e.arm == Arm::Adaptive).map(report));
        for e in evals.iter().filter(|e| e.arm == Arm::Static) {
            argv.extend(argv!["--static", report(e)]);
        }
        let artifact =
            Artifact::Rounds { tasks: self.tasks.clone(), rounds: spec.rounds, paired: spec.round.static_baseline };
        self.skill(id, evals.to_vec(), id.dir(run).join("report.json"), artifact, argv)
    }
}

/// The distribution `attribute` writes (`embodirsi attribute`'s file name).
pub const DISTRIBUTION: &str = "distribution.json";

/// The workflow's skills, in dependency order, for the run folder `run`.
pub fn workflow(spec: &WorkflowSpec, run: &Path) -> Result<Vec<Skill>> {
    let tasks = spec.tasks()?;
    let c = Common {
        spec,
        run,
        task_args: spec.task.iter().flat_map(|t| argv!["--task", t]).collect(),
        threads: spec.threads.iter().flat_map(|t| argv!["--threads", t]).collect(),
        station: spec.station_args(),
        arm: spec.arm_name()?,
        prompt: spec.instructions()?.into_iter().next().unwrap_or_default(),
        tasks: tasks.clone(),
    };
    let check = &spec.scene_check;
    let id = SkillId::r0(SkillKind::Scene);
    let mut argv = argv![PROGRAM, "scene", "check", "--scene", spec.scene];
    argv.extend(c.task_args.iter().cloned());
    argv.extend(argv!["--attempts", check.attempts, "--image-size", check.image_size]);
    argv.extend(argv!["--report", scene_check_path(run).display(), "--seed", spec.seed]);
    argv.extend(c.threads.iter().cloned());
    argv.extend(c.station.iter().cloned());
    let scene = c.skill(id, Vec::new(), scene_check_path(run), Artifact::SceneCheck { tasks: tasks.clone() }, argv);
    let prepare = |kind: SkillKind, verb: &str, out: PathBuf, artifact: Artifact, needs: Vec<SkillId>| {
        let mut argv = argv![PROGRAM, "scene", verb, "--scene", spec.scene];
        argv.extend(c.task_args.iter().cloned());
        if kind == SkillKind::Capture {
            argv.extend(argv!["--image-size", check.image_size]);
        }
        argv.extend(argv!["--out", out.display()]);
        argv.extend(c.station.iter().cloned());
        c.skill(SkillId::r0(kind), needs, out, artifact, argv)
    };
    let needs_scene = vec![id];
    let config_path = scene_record_path(run, SkillKind::Config);
    let config = prepare(
        SkillKind::Config,
        "config",
        config_path,
        Artifact::SceneConfig { tasks: tasks.clone() },
        needs_scene.clone(),
    );
    let grasp_path = scene_record_path(run, SkillKind::Grasp);
    let needs_config = vec![SkillId::r0(SkillKind::Config)];
    let grasp =
        prepare(SkillKind::Grasp, "grasps", grasp_path, Artifact::Grasps { tasks: tasks.clone() }, needs_config);
    let views = SkillId::r0(SkillKind::Capture).dir(run).join("views");
    let capture =
        prepare(SkillKind::Capture, "capture", views, Artifact::Capture { size: check.image_size }, needs_scene);

    let adaptive = Arm::Adaptive;
    let mut skills = vec![scene, config, grasp, capture];
    skills.extend([c.motion(0, adaptive, spec.motion.episodes), c.train(0, adaptive, spec.train.epochs)]);
    skills.push(c.eval(0, adaptive));
    let r = &spec.round;
    let mut arms = vec![adaptive];
    if r.static_baseline {
        arms.push(Arm::Static);
    }
    for k in 1..=spec.rounds {
        for &arm in &arms {
            let budget = r.budget(k);
            if arm == Arm::Adaptive {
                skills.extend(c.round_skills(k));
                skills.extend([c.motion(k, arm, budget.episodes), c.data(k, arm)]);
            } else {
                // The same cumulative budget as the RSI loop's round, all new p_0
                // demonstrations.
                skills.extend([c.motion(k, arm, budget.episodes + budget.retain), c.data(k, arm)]);
            }
            if r.value_epochs > 0 {
                skills.extend(c.value_skills(k, arm));
            }
            skills.extend([c.train(k, arm, r.epochs), c.eval(k, arm)]);
        }
    }
    if spec.rounds > 0 {
        let evals: Vec<SkillId> = skills.iter().filter(|s| s.id.kind == SkillKind::Eval).map(|s| s.id).collect();
        skills.push(c.compare(&evals));
    }
    if let Some(cluster) = &spec.cluster {
        for s in skills.iter_mut().filter(|s| cluster.skills.iter().any(|k| k == s.id.kind.name())) {
            sharded(s, cluster)?;
        }
    }
    Ok(skills)
}

/// Makes `skill`'s job the Ray driver around its command: the shards in the job's folder,
/// merged into the command's `--out`, each shard with `cluster.cpus` threads.
fn sharded(skill: &mut Skill, cluster: &crate::spec::ClusterSpec) -> Result<()> {
    let mut stage: Vec<String> = Vec::new();
    let mut out = None;
    let mut args = skill.argv.iter().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = args.next().cloned(),
            // The driver gives each shard its own.
            "--threads" => {
                args.next();
            }
            _ => stage.push(a.clone()),
        }
    }
    let out = out.ok_or_else(|| Error::InvalidSpec {
        field: "cluster.skills".into(),
        reason: format!("{}'s command names no --out to merge into", skill.id),
    })?;
    let mut argv = argv![cluster.python, "-m", "embodirsi.ray", "--out", format!("{JOB_DIR}/shards"), "--merged", out];
    argv.extend(argv!["--shards", cluster.shards, "--cpus", cluster.cpus, "--exe", PROGRAM]);
    if let Some(address) = &cluster.address {
        argv.extend(argv!["--address", address]);
    }
    argv.push("--".into());
    argv.extend(stage);
    skill.argv = argv;
    skill.backend = Backend::Ray;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_workflow_examples_are_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
        let mut checked = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let spec = WorkflowSpec::from_toml(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
                workflow(&spec, Path::new("/run")).unwrap();
                checked += 1;
            }
        }
        assert!(checked >= 2, "{checked} examples in {}", dir.display());
    }

    #[test]
    fn the_workflow_is_in_dependency_order_and_names_its_outputs() {
        let mut spec = WorkflowSpec::new("s3");
        spec.task = Some("S3-2".into());
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        let ids: Vec<SkillId> = skills.iter().map(|s| s.id).collect();
        let r0 = [
            SkillKind::Scene,
            SkillKind::Config,
            SkillKind::Grasp,
            SkillKind::Capture,
            SkillKind::Motion,
            SkillKind::Train,
            SkillKind::Eval,
        ];
        assert_eq!(ids, r0.map(SkillId::r0));
        assert!(matches!(SkillId::parse("grasps"), Err(Error::UnknownSkill { .. })));
        assert_eq!(skills[4].outputs[0].artifact, Artifact::Dataset { episodes: 50 });
        // The demonstrations wait for the scene's check and preparation.
        assert_eq!(skills[4].needs, r0[..4].iter().map(|k| SkillId::r0(*k)).collect::<Vec<_>>());
        assert_eq!(skills[2].argv[..3], [PROGRAM, "scene", "grasps"].map(String::from));
        assert_eq!(skills[2].needs, [SkillId::r0(SkillKind::Config)]);
        assert_eq!(skills[3].outputs[0].artifact, Artifact::Capture { size: 224 });
        assert!(skills[6].argv.windows(2).any(|w| w == ["--policy", "/run/train/policy"]));

        spec.train.command = Some(vec!["python".into(), "train.py".into(), "{dataset}".into(), "{out}".into()]);
        spec.eval.policy_server = Some(vec!["serve".into(), "{checkpoint}".into(), "{port}".into()]);
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        let argv = &skills[5].argv;
        assert_eq!(argv[..5], [PROGRAM, "workflow", "external-train", "--checkpoint", "/run/train/policy"]);
        assert!(argv.windows(2).any(|w| w == ["--record", "/run/train/probe.json"]), "{argv:?}");
        assert!(argv.windows(2).any(|w| w == ["--server", r#"["serve","{checkpoint}","{port}"]"#]), "{argv:?}");
        let trainer = &argv[argv.iter().position(|a| a == "--").unwrap() + 1..];
        assert_eq!(trainer, ["python", "train.py", "/run/motion/demos", "/run/train/policy"]);
        assert_eq!(skills[5].outputs[0].artifact, Artifact::ExternalCheckpoint);
        assert_eq!(skills[6].server.as_deref().unwrap(), ["serve", "/run/train/policy", "{port}"]);
        assert!(skills[6].argv.windows(2).any(|w| w == ["--policy", "ws://127.0.0.1:{port}"]));
    }

    #[test]
    fn rounds_are_a_graph_in_dependency_order_whose_names_read_back() {
        let mut spec = WorkflowSpec::new("s3");
        spec.rounds = 2;
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        assert_eq!(skills.len(), 7 + 2 * 8 + 1);
        assert_eq!(skills.last().unwrap().id, SkillId::COMPARE);
        for (i, s) in skills.iter().enumerate() {
            assert!(i == 0 || skills[i - 1].id < s.id, "{} is out of order", s.id);
            assert_eq!(SkillId::parse(&s.id.name()).unwrap(), s.id);
            for need in &s.needs {
                assert!(skills[..i].iter().any(|e| e.id == *need), "{} needs {need}, which is not before it", s.id);
            }
        }
        let named = |n: &str| skills.iter().find(|s| s.id.name() == n).unwrap();
        // Round 2 rolls out round 1's policy, accumulates onto round 1's data and starts
        // its training from round 1's checkpoint.
        assert!(named("r2/rollouts").argv.windows(2).any(|w| w == ["--policy", "/run/r1/train/policy"]));
        assert!(
            named("r2/data")
                .argv
                .ends_with(&["/run/r1/data/merged", "/run/r2/rollouts/data", "/run/r2/motion/demos"].map(String::from))
        );
        assert!(named("r2/train").argv.windows(2).any(|w| w == ["--init", "/run/r1/train/policy"]));
        assert!(named("r2/train").argv.windows(2).any(|w| w == ["--dataset", "/run/r2/annotate/data"]));
        assert!(named("r2/value").argv.windows(2).any(|w| w == ["--init", "/run/r1/value/model"]));
        spec.round.value_epochs = 0;
        let plain = workflow(&spec, Path::new("/run")).unwrap();
        assert_eq!(plain.len(), 7 + 2 * 6 + 1, "no value model: no value or annotate skills");
        let train = plain.iter().find(|s| s.id.name() == "r2/train").unwrap();
        assert!(train.argv.windows(2).any(|w| w == ["--dataset", "/run/r2/data/merged"]));
        assert!(
            named("r2/motion").argv.windows(2).any(|w| w == ["--distribution", "/run/r2/attribute/distribution.json"])
        );
        for bad in [
            "r0/train",
            "r/train",
            "rx/eval",
            "r1/grasp",
            "r1/",
            "static/train",
            "static/r1/rollouts",
            "r1/compare",
            "r2/config",
        ] {
            assert!(SkillId::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_static_baseline_spends_the_rounds_budget_on_initial_demonstrations_from_the_same_r0() {
        let mut spec = WorkflowSpec::new("s3");
        spec.rounds = 2;
        spec.round.static_baseline = true;
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        assert_eq!(skills.len(), 7 + 2 * 8 + 2 * 6 + 1);
        for (i, s) in skills.iter().enumerate() {
            assert!(i == 0 || skills[i - 1].id < s.id, "{} is out of order", s.id);
            assert_eq!(SkillId::parse(&s.id.name()).unwrap(), s.id, "{}", s.id);
            for need in &s.needs {
                assert!(skills[..i].iter().any(|e| e.id == *need), "{} needs {need}, which is not before it", s.id);
            }
        }
        let named = |n: &str| skills.iter().find(|s| s.id.name() == n).unwrap_or_else(|| panic!("no {n}"));
        let has = |n: &str, w: [&str; 2]| named(n).argv.windows(2).any(|x| x == w);
        // All new p_0 demonstrations, as many as the loop's new and kept ones.
        let motion = named("static/r1/motion");
        assert!(!motion.argv.iter().any(|a| a == "--distribution"), "{:?}", motion.argv);
        assert!(has("static/r1/motion", ["--episodes", "110"]));
        assert!(has("static/r1/motion", ["--out", "/run/static/r1/motion/demos"]));
        assert_eq!(motion.needs, [SkillId::r0(SkillKind::Scene)]);
        assert_eq!(motion.outputs[0].artifact, Artifact::Dataset { episodes: 110 * 4 });
        let seed = |n: &str| named(n).argv.windows(2).find(|w| w[0] == "--seed").unwrap()[1].clone();
        assert_ne!(seed("static/r1/motion"), seed("r1/motion"), "the arms' resets are their own");
        // It accumulates on R0's data, then its own, and trains from R0's policy, then its own.
        assert!(
            named("static/r1/data")
                .argv
                .ends_with(&["/run/motion/demos", "/run/static/r1/motion/demos"].map(String::from))
        );
        assert!(
            named("static/r2/data")
                .argv
                .ends_with(&["/run/static/r1/data/merged", "/run/static/r2/motion/demos"].map(String::from))
        );
        assert!(has("static/r1/train", ["--init", "/run/train/policy"]));
        assert!(has("static/r2/train", ["--init", "/run/static/r1/train/policy"]));
        assert!(has("static/r2/train", ["--dataset", "/run/static/r2/annotate/data"]));
        assert!(has("static/r2/value", ["--init", "/run/static/r1/value/model"]));
        // Evaluated on the loop's resets; compared round by round.
        assert_eq!(seed("static/r2/eval"), seed("r2/eval"));
        assert!(has("static/r2/eval", ["--policy", "/run/static/r2/train/policy"]));
        let compare = named("compare");
        assert_eq!(compare.needs.len(), 5, "R0 and two rounds of each arm: {:?}", compare.needs);
        assert!(compare.argv.windows(2).any(|w| w == ["--budgets", "50,160,270"]), "{:?}", compare.argv);
        assert!(compare.argv.windows(2).any(|w| w == ["--static", "/run/static/r2/eval/report.json"]));
        assert_eq!(
            compare.outputs[0].artifact,
            Artifact::Rounds { tasks: spec.tasks().unwrap(), rounds: 2, paired: true }
        );
    }

    #[test]
    fn per_round_budgets_and_the_station_reach_every_skill_that_needs_them() {
        use crate::spec::{LiveSpec, RoundBudget};
        let mut spec = WorkflowSpec::new("s3");
        spec.rounds = 2;
        spec.round.static_baseline = true;
        spec.motion.episodes = 5;
        spec.round.budgets = vec![
            RoundBudget { rollouts: 10, retain: 5, episodes: 10 },
            RoundBudget { rollouts: 20, retain: 10, episodes: 10 },
        ];
        spec.arm = Some("vx300s".into());
        spec.live = Some(LiveSpec { bind: "127.0.0.1:9000".into(), wait_s: 0.0 });
        spec.motion.image_size = 64;
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        let named = |n: &str| skills.iter().find(|s| s.id.name() == n).unwrap_or_else(|| panic!("{n}"));
        let value = |n: &str, flag: &str| {
            named(n).argv.windows(2).find(|w| w[0] == flag).map(|w| w[1].clone()).unwrap_or_default()
        };
        assert_eq!(value("r1/rollouts", "--per-task"), "10");
        assert_eq!(value("r2/rollouts", "--retain"), "10");
        assert_eq!(value("r2/motion", "--episodes"), "10");
        assert_eq!(value("static/r1/motion", "--episodes"), "15");
        assert_eq!(value("static/r2/motion", "--episodes"), "20");
        assert_eq!(value("compare", "--budgets"), "5,20,40");
        // The kept rollouts merge with the demonstrations: their size, not the policy's view.
        assert_eq!(value("r1/rollouts", "--record-image-size"), "64");
        assert_eq!(value("r1/rollouts", "--image-size"), "224");
        for n in ["scene", "config", "grasp", "capture", "motion", "eval", "r1/rollouts", "static/r2/motion"] {
            assert_eq!(value(n, "--arm"), "vx300s", "{n}");
        }
        // The trainer gets the model for the tools' forward kinematics.
        assert_eq!(value("r2/train", "--arm"), "vx300s");
        for n in ["eval", "r1/rollouts", "static/r1/eval"] {
            assert_eq!(value(n, "--live-bind"), "127.0.0.1:9000", "{n}");
        }
        assert_eq!(value("motion", "--live-bind"), "");
    }

    #[test]
    fn a_cluster_makes_the_sharded_skills_ray_drivers_around_their_commands() {
        let mut spec = WorkflowSpec::new("s3");
        spec.rounds = 1;
        spec.threads = Some(2);
        spec.cluster = Some(crate::spec::ClusterSpec {
            backend: "ray".into(),
            shards: 3,
            cpus: 2,
            address: Some("auto".into()),
            python: "python3".into(),
            skills: vec!["rollouts".into(), "eval".into()],
        });
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        let named = |n: &str| skills.iter().find(|s| s.id.name() == n).unwrap();
        let eval = named("r1/eval");
        assert_eq!(eval.backend, Backend::Ray);
        let split = eval.argv.iter().position(|a| a == "--").unwrap();
        let driver = &eval.argv[..split];
        assert_eq!(driver[..5], ["python3", "-m", "embodirsi.ray", "--out", "{job_dir}/shards"].map(String::from));
        assert!(driver.windows(2).any(|w| w == ["--merged", "/run/r1/eval"]), "{driver:?}");
        assert!(driver.windows(2).any(|w| w == ["--exe", PROGRAM]), "{driver:?}");
        // The stage is the command without the flags the driver sets.
        let stage = &eval.argv[split + 1..];
        assert_eq!(stage[0], "eval");
        assert!(!stage.iter().any(|a| a == "--out" || a == "--threads"), "{stage:?}");
        assert_eq!(named("r1/rollouts").backend, Backend::Ray);
        assert_eq!(named("r1/motion").backend, Backend::Builtin);
        assert_eq!(named("r1/train").backend, Backend::Builtin);
        // A collection shards by subtask; a policy server stays on this machine.
        let mut one_task = spec.clone();
        one_task.task = Some("S3-2".into());
        one_task.cluster.as_mut().unwrap().skills.push("motion".into());
        assert!(matches!(one_task.check(), Err(Error::InvalidSpec { field, .. }) if field == "cluster.shards"));
        let mut served = spec.clone();
        served.eval.policy_server = Some(vec!["serve".into(), "{port}".into()]);
        assert!(matches!(served.check(), Err(Error::InvalidSpec { field, .. }) if field == "cluster.skills"));
        spec.cluster.as_mut().unwrap().skills = vec!["train".into()];
        assert!(matches!(spec.check(), Err(Error::InvalidSpec { field, .. }) if field == "cluster.skills"));
    }
}
