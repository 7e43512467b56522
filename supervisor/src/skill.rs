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
/// motion, data, train and eval).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum SkillKind {
    /// The scene compiles and every subtask makes demonstrations (`scene check`).
    Scene,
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
}

impl SkillKind {
    /// Every kind, in dependency order.
    pub const ALL: [SkillKind; 9] = [
        SkillKind::Scene,
        SkillKind::Rollouts,
        SkillKind::Attribute,
        SkillKind::Motion,
        SkillKind::Data,
        SkillKind::Value,
        SkillKind::Annotate,
        SkillKind::Train,
        SkillKind::Eval,
    ];

    /// The kind's name (as in `workflow.toml`, the CLI and the MCP tools).
    pub fn name(self) -> &'static str {
        match self {
            SkillKind::Scene => "scene",
            SkillKind::Rollouts => "rollouts",
            SkillKind::Attribute => "attribute",
            SkillKind::Motion => "motion",
            SkillKind::Data => "data",
            SkillKind::Value => "value",
            SkillKind::Annotate => "annotate",
            SkillKind::Train => "train",
            SkillKind::Eval => "eval",
        }
    }
}

impl std::fmt::Display for SkillKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One skill of a workflow: a kind in a round. Its name is the kind's for R0 (`train`)
/// and `rK/kind` after (`r1/train`), which is also its folder in the run. The order is
/// the workflow's dependency order: by round, then by kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SkillId {
    /// 0 for R0.
    pub round: u32,
    /// What it does.
    pub kind: SkillKind,
}

impl SkillId {
    /// A skill of R0.
    pub const fn r0(kind: SkillKind) -> SkillId {
        SkillId { round: 0, kind }
    }

    /// A skill of round `round`.
    pub const fn of(round: u32, kind: SkillKind) -> SkillId {
        SkillId { round, kind }
    }

    /// `train`, `r1/train`.
    pub fn name(&self) -> String {
        match self.round {
            0 => self.kind.name().to_string(),
            k => format!("r{k}/{}", self.kind.name()),
        }
    }

    /// A skill by name, or [`Error::UnknownSkill`] naming the kinds there are (whether
    /// the workflow has it is [`crate::Supervisor::skill`]'s question).
    pub fn parse(name: &str) -> Result<SkillId> {
        let unknown = || Error::UnknownSkill {
            name: name.into(),
            known: SkillKind::ALL.iter().map(|k| k.name().to_string()).collect(),
        };
        let (round, kind) = match name.split_once('/') {
            Some((r, kind)) => {
                let k: u32 = r.strip_prefix('r').and_then(|n| n.parse().ok()).ok_or_else(unknown)?;
                if k == 0 {
                    return Err(unknown());
                }
                (k, kind)
            }
            None => (0, name),
        };
        let kind = SkillKind::ALL.into_iter().find(|k| k.name() == kind).ok_or_else(unknown)?;
        Ok(SkillId { round, kind })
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
            "description": "A skill: scene, motion, train or eval of R0, or rK/KIND of round K (rollouts, attribute, motion, data, train, eval)"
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
    SkillId::of(round, SkillKind::Motion).dir(run).join("demos")
}

/// The data of round `round`: R0's demonstrations, later the accumulated data (what the
/// next round accumulates onto).
pub fn training_data(run: &Path, round: u32) -> PathBuf {
    match round {
        0 => dataset_dir(run, 0),
        k => SkillId::of(k, SkillKind::Data).dir(run).join("merged"),
    }
}

/// The value model `value` of round `round` writes.
pub fn value_dir(run: &Path, round: u32) -> PathBuf {
    SkillId::of(round, SkillKind::Value).dir(run).join("model")
}

/// The labelled copy `annotate` of round `round` writes.
pub fn annotated_dir(run: &Path, round: u32) -> PathBuf {
    SkillId::of(round, SkillKind::Annotate).dir(run).join("data")
}

/// What round `round`'s policy trains on, and the skill that makes it: the labelled
/// copy when the rounds train a value model, the data itself otherwise.
fn policy_data(spec: &WorkflowSpec, run: &Path, round: u32) -> (PathBuf, SkillId) {
    match round {
        0 => (dataset_dir(run, 0), SkillId::r0(SkillKind::Motion)),
        k if spec.round.value_epochs > 0 => (annotated_dir(run, k), SkillId::of(k, SkillKind::Annotate)),
        k => (training_data(run, k), SkillId::of(k, SkillKind::Data)),
    }
}

/// The checkpoint folder `train` of round `round` writes.
pub fn checkpoint_dir(run: &Path, round: u32) -> PathBuf {
    SkillId::of(round, SkillKind::Train).dir(run).join("policy")
}

/// The report `eval` of round `round` writes.
pub fn report_path(run: &Path, round: u32) -> PathBuf {
    SkillId::of(round, SkillKind::Eval).dir(run).join("report.json")
}

/// The scene check's report `scene` writes.
pub fn scene_check_path(run: &Path) -> PathBuf {
    SkillId::r0(SkillKind::Scene).dir(run).join("check.json")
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

    /// The demonstrations of round `round`: p_0 for R0, the adapted distribution after.
    fn motion(&self, round: u32, episodes: u32) -> Skill {
        let (spec, run) = (self.spec, self.run);
        let id = SkillId::of(round, SkillKind::Motion);
        let mut argv = argv![PROGRAM, "collect", "--scene", spec.scene];
        argv.extend(self.task_args.iter().cloned());
        argv.extend(argv!["--episodes", episodes, "--image-size", spec.motion.image_size]);
        argv.extend(argv!["--out", dataset_dir(run, round).display()]);
        // Each round's resets (and so its episodes' ids) are its own.
        argv.extend(argv!["--seed", spec.seed ^ (u64::from(round) << 40)]);
        let mut needs = vec![SkillId::r0(SkillKind::Scene)];
        if round > 0 {
            let attribute = SkillId::of(round, SkillKind::Attribute);
            argv.extend(argv!["--round", round, "--distribution", attribute.dir(run).join(DISTRIBUTION).display()]);
            needs = vec![attribute];
        }
        argv.extend(self.threads.iter().cloned());
        let artifact = Artifact::Dataset { episodes: u64::from(episodes) * self.tasks.len() as u64 };
        self.skill(id, needs, dataset_dir(run, round), artifact, argv)
    }

    fn train(&self, round: u32, epochs: u32) -> Skill {
        let (spec, run) = (self.spec, self.run);
        let ((data, data_skill), checkpoint) = (policy_data(spec, run, round), checkpoint_dir(run, round));
        let id = SkillId::of(round, SkillKind::Train);
        let t = &spec.train;
        match &t.command {
            Some(template) => {
                let fill = |a: &String| {
                    a.replace("{dataset}", &data.display().to_string())
                        .replace("{out}", &checkpoint.display().to_string())
                        .replace("{epochs}", &epochs.to_string())
                        .replace("{seed}", &spec.seed.to_string())
                };
                let mut argv: Vec<String> = template.iter().map(fill).collect();
                let mut needs = vec![data_skill];
                if round > 0 && !t.init_args.is_empty() {
                    let init = checkpoint_dir(run, round - 1).display().to_string();
                    argv.extend(t.init_args.iter().map(|a| fill(a).replace("{init}", &init)));
                    needs.push(SkillId::of(round - 1, SkillKind::Train));
                }
                let skill = self.skill(id, needs, checkpoint, Artifact::ExternalCheckpoint, argv);
                Skill { backend: Backend::External, ..skill }
            }
            None => {
                let mut argv = argv![PROGRAM, "train", "--dataset", data.display(), "--out", checkpoint.display()];
                argv.extend(argv!["--epochs", epochs, "--image-size", t.image_size, "--seed", spec.seed]);
                let mut needs = vec![data_skill];
                if round > 0 {
                    // The paper's rounds continue from the previous round's policy.
                    argv.extend(argv!["--init", checkpoint_dir(run, round - 1).display()]);
                    needs.push(SkillId::of(round - 1, SkillKind::Train));
                }
                argv.extend(t.args.iter().cloned());
                let artifact = Artifact::Checkpoint { epochs, tasks: self.tasks.len() };
                self.skill(id, needs, checkpoint, artifact, argv)
            }
        }
    }

    fn eval(&self, round: u32) -> Skill {
        let (spec, run) = (self.spec, self.run);
        let e = &spec.eval;
        let id = SkillId::of(round, SkillKind::Eval);
        let (policy, server, backend) = self.policy(&checkpoint_dir(run, round));
        let mut argv = argv![PROGRAM, "eval", "--scene", spec.scene, "--policy", policy];
        argv.extend(self.task_args.iter().cloned());
        argv.extend(argv!["--episodes", e.episodes, "--max-seconds", e.max_seconds, "--image-size", e.image_size]);
        // Every round is evaluated on the same resets: its figures pair with R0's.
        argv.extend(argv!["--out", id.dir(run).display(), "--seed", spec.seed]);
        argv.extend(self.threads.iter().cloned());
        argv.extend(e.args.iter().cloned());
        let artifact = Artifact::Report { tasks: self.tasks.clone(), episodes: e.episodes };
        let needs = vec![SkillId::of(round, SkillKind::Train)];
        Skill { backend, server, ..self.skill(id, needs, report_path(run, round), artifact, argv) }
    }

    /// Round `k`'s rollouts (of round `k - 1`'s policy), attribution and accumulation.
    fn round_skills(&self, k: u32) -> [Skill; 3] {
        let (spec, run, r) = (self.spec, self.run, &self.spec.round);
        let rollouts = SkillId::of(k, SkillKind::Rollouts);
        let (policy, server, backend) = self.policy(&checkpoint_dir(run, k - 1));
        let mut argv = argv![PROGRAM, "rollouts", "--scene", spec.scene, "--policy", policy];
        argv.extend(self.task_args.iter().cloned());
        argv.extend(argv!["--per-task", r.rollouts, "--retain", r.retain, "--round", k]);
        argv.extend(argv!["--seed", spec.seed ^ (u64::from(k) << 32), "--max-seconds", r.max_seconds]);
        argv.extend(argv!["--image-size", spec.eval.image_size, "--out", rollouts.dir(run).display()]);
        argv.extend(self.threads.iter().cloned());
        argv.extend(r.rollout_args.iter().cloned());
        let artifact = Artifact::Rollouts { tasks: self.tasks.clone(), per_task: r.rollouts };
        let needs = vec![SkillId::of(k - 1, SkillKind::Train)];
        let rollout_skill = Skill { backend, server, ..self.skill(rollouts, needs, rollouts.dir(run), artifact, argv) };

        let attribute = SkillId::of(k, SkillKind::Attribute);
        let mut argv = argv![PROGRAM, "attribute", "--scene", spec.scene, "--rollouts", rollouts.dir(run).display()];
        argv.extend(argv!["--alpha", r.alpha, "--out", attribute.dir(run).display()]);
        argv.extend(r.attribute_args.iter().cloned());
        let attribute_skill =
            self.skill(attribute, vec![rollouts], attribute.dir(run).join(DISTRIBUTION), Artifact::Distribution, argv);

        let data = SkillId::of(k, SkillKind::Data);
        let previous = if k == 1 { SkillId::r0(SkillKind::Motion) } else { SkillId::of(k - 1, SkillKind::Data) };
        let inputs = vec![training_data(run, k - 1), rollouts.dir(run).join("data"), dataset_dir(run, k)];
        let mut argv = argv![PROGRAM, "dataset", "merge", "--out", training_data(run, k).display()];
        argv.extend(inputs.iter().map(|p| p.display().to_string()));
        let needs = vec![previous, rollouts, SkillId::of(k, SkillKind::Motion)];
        let data_skill = self.skill(data, needs, training_data(run, k), Artifact::Accumulated { inputs }, argv);
        [rollout_skill, attribute_skill, data_skill]
    }

    /// Round `k`'s value model and the labelled copy of its data.
    fn value_skills(&self, k: u32) -> [Skill; 2] {
        let (spec, run, r) = (self.spec, self.run, &self.spec.round);
        let (data, model) = (training_data(run, k), value_dir(run, k));
        let id = SkillId::of(k, SkillKind::Value);
        let mut argv = argv![PROGRAM, "train", "--value", "--dataset", data.display(), "--out", model.display()];
        argv.extend(argv!["--epochs", r.value_epochs, "--image-size", spec.train.image_size, "--seed", spec.seed]);
        let mut needs = vec![SkillId::of(k, SkillKind::Data)];
        if k > 1 {
            // As the policy, each round's value model continues from the previous one's.
            argv.extend(argv!["--init", value_dir(run, k - 1).display()]);
            needs.push(SkillId::of(k - 1, SkillKind::Value));
        }
        let artifact = Artifact::ValueModel { epochs: r.value_epochs, tasks: self.tasks.len() };
        let value = self.skill(id, needs, model.clone(), artifact, argv);

        let id = SkillId::of(k, SkillKind::Annotate);
        let out = annotated_dir(run, k);
        let mut argv = argv![PROGRAM, "annotate", "--dataset", data.display(), "--value", model.display()];
        argv.extend(argv!["--out", out.display()]);
        argv.extend(r.annotate_args.iter().cloned());
        let needs = vec![SkillId::of(k, SkillKind::Data), SkillId::of(k, SkillKind::Value)];
        [value, self.skill(id, needs, out, Artifact::Annotated { source: data }, argv)]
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
        tasks: tasks.clone(),
    };
    let check = &spec.scene_check;
    let id = SkillId::r0(SkillKind::Scene);
    let mut argv = argv![PROGRAM, "scene", "check", "--scene", spec.scene];
    argv.extend(c.task_args.iter().cloned());
    argv.extend(argv!["--attempts", check.attempts, "--image-size", check.image_size]);
    argv.extend(argv!["--out", id.dir(run).join("views").display()]);
    argv.extend(argv!["--report", scene_check_path(run).display(), "--seed", spec.seed]);
    argv.extend(c.threads.iter().cloned());
    let scene = c.skill(id, Vec::new(), scene_check_path(run), Artifact::SceneCheck { tasks }, argv);

    let mut skills = vec![scene, c.motion(0, spec.motion.episodes), c.train(0, spec.train.epochs), c.eval(0)];
    for k in 1..=spec.rounds {
        let [rollouts, attribute, data] = c.round_skills(k);
        skills.extend([rollouts, attribute, c.motion(k, spec.round.episodes), data]);
        if spec.round.value_epochs > 0 {
            skills.extend(c.value_skills(k));
        }
        skills.extend([c.train(k, spec.round.epochs), c.eval(k)]);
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
        let r0 = [SkillKind::Scene, SkillKind::Motion, SkillKind::Train, SkillKind::Eval].map(SkillId::r0);
        assert_eq!(ids, r0);
        assert!(matches!(SkillId::parse("grasp"), Err(Error::UnknownSkill { .. })));
        assert_eq!(skills[1].outputs[0].artifact, Artifact::Dataset { episodes: 50 });
        assert!(skills[3].argv.windows(2).any(|w| w == ["--policy", "/run/train/policy"]));

        spec.train.command = Some(vec!["python".into(), "train.py".into(), "{dataset}".into(), "{out}".into()]);
        spec.eval.policy_server = Some(vec!["serve".into(), "{checkpoint}".into(), "{port}".into()]);
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        assert_eq!(skills[2].argv, ["python", "train.py", "/run/motion/demos", "/run/train/policy"]);
        assert_eq!(skills[2].outputs[0].artifact, Artifact::ExternalCheckpoint);
        assert_eq!(skills[3].server.as_deref().unwrap(), ["serve", "/run/train/policy", "{port}"]);
        assert!(skills[3].argv.windows(2).any(|w| w == ["--policy", "ws://127.0.0.1:{port}"]));
    }

    #[test]
    fn rounds_are_a_graph_in_dependency_order_whose_names_read_back() {
        let mut spec = WorkflowSpec::new("s3");
        spec.rounds = 2;
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        assert_eq!(skills.len(), 4 + 2 * 8);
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
        assert_eq!(plain.len(), 4 + 2 * 6, "no value model: no value or annotate skills");
        let train = plain.iter().find(|s| s.id.name() == "r2/train").unwrap();
        assert!(train.argv.windows(2).any(|w| w == ["--dataset", "/run/r2/data/merged"]));
        assert!(
            named("r2/motion").argv.windows(2).any(|w| w == ["--distribution", "/run/r2/attribute/distribution.json"])
        );
        for bad in ["r0/train", "r/train", "rx/eval", "r1/grasp", "r1/"] {
            assert!(SkillId::parse(bad).is_err(), "{bad}");
        }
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
