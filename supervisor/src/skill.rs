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

/// An argv from anything that displays (flags, numbers, paths as `.display()`).
macro_rules! argv {
    ($($arg:expr),* $(,)?) => { vec![$($arg.to_string()),*] };
}

/// The workflow's skills, in dependency order, for the run folder `run`.
pub fn workflow(spec: &WorkflowSpec, run: &Path) -> Result<Vec<Skill>> {
    let tasks = spec.tasks()?;
    let (dataset, checkpoint) = (dataset_dir(run), checkpoint_dir(run));
    let mut common = argv!["--seed", spec.seed];
    if let Some(t) = spec.threads {
        common.extend(argv!["--threads", t]);
    }
    let task_args: Vec<String> = spec.task.iter().flat_map(|t| argv!["--task", t]).collect();

    let c = &spec.scene_check;
    let mut scene_argv = argv![PROGRAM, "scene", "check", "--scene", spec.scene];
    scene_argv.extend(task_args.iter().cloned());
    scene_argv.extend(argv!["--attempts", c.attempts, "--image-size", c.image_size]);
    scene_argv.extend(argv!["--out", SkillKind::Scene.dir(run).join("views").display()]);
    scene_argv.extend(argv!["--report", scene_check_path(run).display()]);
    scene_argv.extend(common.iter().cloned());
    let scene = Skill {
        kind: SkillKind::Scene,
        outputs: vec![Output { path: scene_check_path(run), artifact: Artifact::SceneCheck { tasks: tasks.clone() } }],
        backend: Backend::Builtin,
        argv: scene_argv,
        server: None,
    };

    let m = &spec.motion;
    let mut motion_argv = argv![PROGRAM, "collect", "--scene", spec.scene];
    motion_argv.extend(task_args.iter().cloned());
    motion_argv.extend(argv!["--episodes", m.episodes, "--image-size", m.image_size, "--out", dataset.display()]);
    motion_argv.extend(common.iter().cloned());
    let episodes = u64::from(m.episodes) * tasks.len() as u64;
    let motion = Skill {
        kind: SkillKind::Motion,
        outputs: vec![Output { path: dataset.clone(), artifact: Artifact::Dataset { episodes } }],
        backend: Backend::Builtin,
        argv: motion_argv,
        server: None,
    };

    let t = &spec.train;
    let (train_argv, train_backend, checkpoint_artifact) = match &t.command {
        Some(template) => {
            let fill = |a: &String| {
                a.replace("{dataset}", &dataset.display().to_string())
                    .replace("{out}", &checkpoint.display().to_string())
                    .replace("{epochs}", &t.epochs.to_string())
                    .replace("{seed}", &spec.seed.to_string())
            };
            (template.iter().map(fill).collect(), Backend::External, Artifact::ExternalCheckpoint)
        }
        None => {
            let mut argv = argv![PROGRAM, "train", "--dataset", dataset.display(), "--out", checkpoint.display()];
            argv.extend(argv!["--epochs", t.epochs, "--image-size", t.image_size, "--seed", spec.seed]);
            argv.extend(t.args.iter().cloned());
            (argv, Backend::Builtin, Artifact::Checkpoint { epochs: t.epochs, tasks: tasks.len() })
        }
    };
    let train = Skill {
        kind: SkillKind::Train,
        outputs: vec![Output { path: checkpoint.clone(), artifact: checkpoint_artifact }],
        backend: train_backend,
        argv: train_argv,
        server: None,
    };

    let e = &spec.eval;
    let (policy, server, eval_backend) = match &e.policy_server {
        Some(template) => {
            let fill = |a: &String| a.replace("{checkpoint}", &checkpoint.display().to_string());
            ("ws://127.0.0.1:{port}".to_string(), Some(template.iter().map(fill).collect()), Backend::PolicyServer)
        }
        None => (checkpoint.display().to_string(), None, Backend::Builtin),
    };
    let mut eval_argv = argv![PROGRAM, "eval", "--scene", spec.scene, "--policy", policy];
    eval_argv.extend(task_args);
    eval_argv.extend(argv!["--episodes", e.episodes, "--max-seconds", e.max_seconds, "--image-size", e.image_size]);
    eval_argv.extend(argv!["--out", SkillKind::Eval.dir(run).display()]);
    eval_argv.extend(common);
    eval_argv.extend(e.args.iter().cloned());
    let eval = Skill {
        kind: SkillKind::Eval,
        outputs: vec![Output { path: report_path(run), artifact: Artifact::Report { tasks, episodes: e.episodes } }],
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
