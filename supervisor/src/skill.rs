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

/// The skills of the scene-to-policy workflow, in dependency order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum SkillKind {
    /// The scene compiles and every subtask makes demonstrations (`scene check`).
    Scene,
    /// Validated expert demonstrations (`collect`): a LeRobot v3.0 dataset.
    Motion,
    /// A policy trained on the demonstrations: a checkpoint.
    Train,
    /// Autonomous evaluation of the policy in the twin: a report.
    Eval,
}

impl SkillKind {
    /// Every skill, in dependency order.
    pub const ALL: [SkillKind; 4] = [SkillKind::Scene, SkillKind::Motion, SkillKind::Train, SkillKind::Eval];

    /// The skill's name (as in `workflow.toml`, the CLI and the MCP tools).
    pub fn name(self) -> &'static str {
        match self {
            SkillKind::Scene => "scene",
            SkillKind::Motion => "motion",
            SkillKind::Train => "train",
            SkillKind::Eval => "eval",
        }
    }

    /// A skill by name, or [`Error::UnknownSkill`] naming the known ones.
    pub fn parse(name: &str) -> Result<SkillKind> {
        SkillKind::ALL.into_iter().find(|k| k.name() == name).ok_or_else(|| Error::UnknownSkill {
            name: name.into(),
            known: SkillKind::ALL.iter().map(|k| k.name().to_string()).collect(),
        })
    }

    /// The skills whose outputs this one reads.
    pub fn needs(self) -> &'static [SkillKind] {
        match self {
            SkillKind::Scene => &[],
            SkillKind::Motion => &[SkillKind::Scene],
            SkillKind::Train => &[SkillKind::Motion],
            SkillKind::Eval => &[SkillKind::Train],
        }
    }

    /// The folder of the run that holds the skill's outputs.
    pub fn dir(self, run: &Path) -> PathBuf {
        run.join(self.name())
    }
}

impl std::fmt::Display for SkillKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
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
}

/// A skill as the workflow runs it: its record and its job's command.
#[derive(Clone, Debug, PartialEq)]
pub struct Skill {
    /// Which skill.
    pub kind: SkillKind,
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

/// The dataset folder `motion` writes.
pub fn dataset_dir(run: &Path) -> PathBuf {
    SkillKind::Motion.dir(run).join("demos")
}

/// The checkpoint folder `train` writes.
pub fn checkpoint_dir(run: &Path) -> PathBuf {
    SkillKind::Train.dir(run).join("policy")
}

/// The report `eval` writes.
pub fn report_path(run: &Path) -> PathBuf {
    SkillKind::Eval.dir(run).join("report.json")
}

/// The scene check's report `scene` writes.
pub fn scene_check_path(run: &Path) -> PathBuf {
    SkillKind::Scene.dir(run).join("check.json")
}

/// The workflow's skills, in dependency order, for the run folder `run`.
pub fn workflow(spec: &WorkflowSpec, run: &Path) -> Result<Vec<Skill>> {
    let tasks = spec.tasks()?;
    let s = |x: &dyn ToString| x.to_string();
    let path = |p: PathBuf| p.display().to_string();
    let mut common = vec![s(&"--seed"), s(&spec.seed)];
    if let Some(t) = spec.threads {
        common.extend([s(&"--threads"), s(&t)]);
    }
    let task_args: Vec<String> = spec.task.iter().flat_map(|t| [s(&"--task"), t.clone()]).collect();

    let mut scene_argv = vec![s(&PROGRAM), s(&"scene"), s(&"check"), s(&"--scene"), spec.scene.clone()];
    scene_argv.extend(task_args.clone());
    scene_argv.extend([
        s(&"--attempts"),
        s(&spec.scene_check.attempts),
        s(&"--image-size"),
        s(&spec.scene_check.image_size),
    ]);
    scene_argv.extend([s(&"--out"), path(SkillKind::Scene.dir(run).join("views"))]);
    scene_argv.extend([s(&"--report"), path(scene_check_path(run))]);
    scene_argv.extend(common.clone());
    let scene = Skill {
        kind: SkillKind::Scene,
        outputs: vec![Output { path: scene_check_path(run), artifact: Artifact::SceneCheck { tasks: tasks.clone() } }],
        backend: Backend::Builtin,
        argv: scene_argv,
        server: None,
    };

    let mut motion_argv = vec![s(&PROGRAM), s(&"collect"), s(&"--scene"), spec.scene.clone()];
    motion_argv.extend(task_args.clone());
    motion_argv.extend([s(&"--episodes"), s(&spec.motion.episodes), s(&"--image-size"), s(&spec.motion.image_size)]);
    motion_argv.extend([s(&"--out"), path(dataset_dir(run))]);
    motion_argv.extend(common.clone());
    let episodes = u64::from(spec.motion.episodes) * tasks.len() as u64;
    let motion = Skill {
        kind: SkillKind::Motion,
        outputs: vec![Output { path: dataset_dir(run), artifact: Artifact::Dataset { episodes } }],
        backend: Backend::Builtin,
        argv: motion_argv,
        server: None,
    };

    let (train_argv, train_backend) = match &spec.train.command {
        Some(template) => {
            let fill = |a: &String| {
                a.replace("{dataset}", &path(dataset_dir(run)))
                    .replace("{out}", &path(checkpoint_dir(run)))
                    .replace("{epochs}", &s(&spec.train.epochs))
                    .replace("{seed}", &s(&spec.seed))
            };
            (template.iter().map(fill).collect(), Backend::External)
        }
        None => {
            let mut argv = vec![s(&PROGRAM), s(&"train"), s(&"--dataset"), path(dataset_dir(run))];
            argv.extend([s(&"--out"), path(checkpoint_dir(run)), s(&"--epochs"), s(&spec.train.epochs)]);
            argv.extend([s(&"--image-size"), s(&spec.train.image_size), s(&"--seed"), s(&spec.seed)]);
            argv.extend(spec.train.args.iter().cloned());
            (argv, Backend::Builtin)
        }
    };
    let checkpoint = match train_backend {
        Backend::External => Artifact::ExternalCheckpoint,
        _ => Artifact::Checkpoint { epochs: spec.train.epochs, tasks: tasks.len() },
    };
    let train = Skill {
        kind: SkillKind::Train,
        outputs: vec![Output { path: checkpoint_dir(run), artifact: checkpoint }],
        backend: train_backend,
        argv: train_argv,
        server: None,
    };

    let (policy, server, eval_backend) = match &spec.eval.policy_server {
        Some(template) => {
            let fill = |a: &String| a.replace("{checkpoint}", &path(checkpoint_dir(run)));
            (s(&"ws://127.0.0.1:{port}"), Some(template.iter().map(fill).collect()), Backend::PolicyServer)
        }
        None => (path(checkpoint_dir(run)), None, Backend::Builtin),
    };
    let mut eval_argv = vec![s(&PROGRAM), s(&"eval"), s(&"--scene"), spec.scene.clone(), s(&"--policy"), policy];
    if let Some(t) = &spec.task {
        eval_argv.extend([s(&"--task"), t.clone()]);
    }
    eval_argv.extend([s(&"--episodes"), s(&spec.eval.episodes), s(&"--max-seconds"), s(&spec.eval.max_seconds)]);
    eval_argv.extend([s(&"--image-size"), s(&spec.eval.image_size), s(&"--out"), path(SkillKind::Eval.dir(run))]);
    eval_argv.extend(common);
    eval_argv.extend(spec.eval.args.iter().cloned());
    let eval = Skill {
        kind: SkillKind::Eval,
        outputs: vec![Output {
            path: report_path(run),
            artifact: Artifact::Report { tasks, episodes: spec.eval.episodes },
        }],
        backend: eval_backend,
        argv: eval_argv,
        server,
    };
    Ok(vec![scene, motion, train, eval])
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
        let kinds: Vec<SkillKind> = skills.iter().map(|s| s.kind).collect();
        assert_eq!(kinds, SkillKind::ALL);
        for (i, s) in skills.iter().enumerate() {
            for need in s.kind.needs() {
                assert!(kinds[..i].contains(need), "{} needs {need}, which comes later", s.kind);
            }
        }
        assert_eq!(skills[1].outputs[0].artifact, Artifact::Dataset { episodes: 50 });
        assert!(skills[3].argv.windows(2).any(|w| w == ["--policy", "/run/train/policy"]));
        assert!(matches!(SkillKind::parse("grasp"), Err(Error::UnknownSkill { .. })));

        spec.train.command = Some(vec!["python".into(), "train.py".into(), "{dataset}".into(), "{out}".into()]);
        spec.eval.policy_server = Some(vec!["serve".into(), "{checkpoint}".into(), "{port}".into()]);
        let skills = workflow(&spec, Path::new("/run")).unwrap();
        assert_eq!(skills[2].argv, ["python", "train.py", "/run/motion/demos", "/run/train/policy"]);
        assert_eq!(skills[2].outputs[0].artifact, Artifact::ExternalCheckpoint);
        assert_eq!(skills[3].server.as_deref().unwrap(), ["serve", "/run/train/policy", "{port}"]);
        assert!(skills[3].argv.windows(2).any(|w| w == ["--policy", "ws://127.0.0.1:{port}"]));
    }
}
