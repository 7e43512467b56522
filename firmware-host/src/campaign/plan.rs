//! The campaign file (TOML): what a campaign runs, and the order of its trials.
//!
//! ```toml
//! kind = "evaluation"            # or "collection" (HIL episodes to a quota per task)
//! run_config = "run.toml"        # the station's `firmware-host run` config, beside this file
//! scene = "s1"                   # a shipped scene or a scene file: its tasks and resets
//! subtasks = ["S1-1", "S1-2"]    # default: every task of the scene
//! trials = 10                    # per subtask; in a collection, episodes marked success
//! order = "shuffled"             # or "blocked" (task after task)
//! seed = 0                       # resets (`embodirsi eval --seed`'s) and the shuffle
//! policy = "ws://127.0.0.1:8000" # the policy (overrides [policy] spec); named in the report
//! [trials_per_task]              # overrides of `trials`
//! "S1-2" = 20
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use sim_twin::Scene;

/// What the campaign's trials are.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// Autonomous evaluation (`[loop] mode = "evaluation"`): the policy alone; a
    /// success or failure mark scores a trial.
    #[default]
    Evaluation,
    /// HIL collection (`[loop] mode = "hil_collection"`): episodes into the dataset; only
    /// an episode marked success fills the task's quota (one marked failure stays in the
    /// dataset, and the slot is done again).
    Collection,
}

/// In which order the trials run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Order {
    /// Task after task, each task's trials in a row.
    #[default]
    Blocked,
    /// Every trial of every task in one seeded shuffle, so that drift over the day
    /// (lighting, battery, wear) does not fall on one task.
    Shuffled,
}

/// The campaign file. See the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignPlan {
    /// Evaluation or collection.
    #[serde(default)]
    pub kind: Kind,
    /// The station's run config, relative to the campaign file.
    pub run_config: PathBuf,
    /// A shipped scene (`s1`) or a scene file (relative to the campaign file).
    pub scene: String,
    /// Task ids; empty: every task of the scene.
    #[serde(default)]
    pub subtasks: Vec<String>,
    /// Trials per subtask (collection: episodes marked success).
    pub trials: u32,
    /// Per-task overrides of `trials`.
    #[serde(default)]
    pub trials_per_task: BTreeMap<String, u32>,
    /// Trial order.
    #[serde(default)]
    pub order: Order,
    /// Seed of the resets and of the shuffle.
    #[serde(default)]
    pub seed: u64,
    /// The policy spec (`ws://...`, `shm:NAME`); unset: the run config's `[policy] spec`.
    #[serde(default)]
    pub policy: Option<String>,
}

/// Most trials one campaign plans (a day on the robot is a few hundred).
pub const MAX_TRIALS: u32 = 100_000;

/// One planned trial: a task and its trial number within the task.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Slot {
    /// Task id.
    pub task: String,
    /// Trial number within the task, from 0 (the reset seed is drawn from it).
    pub task_trial: u32,
}

/// A campaign file read and checked against its scene.
#[derive(Clone, Debug)]
pub struct LoadedPlan {
    /// The file as written.
    pub plan: CampaignPlan,
    /// Its folder: relative paths are taken from here.
    pub dir: PathBuf,
    /// The scene.
    pub scene: Scene,
    /// The subtasks, in the plan's order (every task of the scene when it names none).
    pub subtasks: Vec<String>,
    /// Every trial, in running order.
    pub slots: Vec<Slot>,
}

impl CampaignPlan {
    /// Trials planned for `task`.
    pub fn trials_of(&self, task: &str) -> u32 {
        self.trials_per_task.get(task).copied().unwrap_or(self.trials)
    }
}

impl LoadedPlan {
    /// Reads `path` and checks it: the scene loads, every subtask is one of its tasks,
    /// trial counts are within bounds.
    pub fn load(path: &Path) -> Result<LoadedPlan> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        LoadedPlan::from_toml_str(&text, &dir).with_context(|| format!("campaign {}", path.display()))
    }

    /// Parses and checks campaign text whose relative paths are taken from `dir`.
    pub fn from_toml_str(text: &str, dir: &Path) -> Result<LoadedPlan> {
        let plan: CampaignPlan = toml::from_str(text).map_err(|e| anyhow::anyhow!("{e}"))?;
        let scene_path = dir.join(&plan.scene);
        let scene_arg =
            if plan.scene.ends_with(".toml") { scene_path.to_string_lossy().into_owned() } else { plan.scene.clone() };
        let scene = Scene::load(&scene_arg).with_context(|| format!("scene = {:?}", plan.scene))?;
        let ids: Vec<&str> = scene.spec.tasks.iter().map(|t| t.id.as_str()).collect();
        let subtasks: Vec<String> =
            if plan.subtasks.is_empty() { ids.iter().map(|s| s.to_string()).collect() } else { plan.subtasks.clone() };
        for (i, t) in subtasks.iter().enumerate() {
            if !ids.contains(&t.as_str()) {
                bail!("subtasks[{i}] = {t:?}: scene {} has the tasks {}", scene.spec.name, ids.join(", "));
            }
            if subtasks[..i].contains(t) {
                bail!("subtasks[{i}] = {t:?} is listed twice");
            }
        }
        for task in plan.trials_per_task.keys() {
            if !subtasks.contains(task) {
                bail!("trials_per_task.{task:?}: not one of the campaign's subtasks ({})", subtasks.join(", "));
            }
        }
        let total: u64 = subtasks.iter().map(|t| u64::from(plan.trials_of(t))).sum();
        if subtasks.iter().any(|t| plan.trials_of(t) == 0) {
            bail!("trials (and every trials_per_task) must be at least 1");
        }
        if total > u64::from(MAX_TRIALS) {
            bail!("the campaign plans {total} trials; at most {MAX_TRIALS}");
        }
        if plan.run_config.as_os_str().is_empty() {
            bail!("run_config is empty: name the station's run config");
        }
        let slots = schedule(&plan, &subtasks);
        Ok(LoadedPlan { dir: dir.to_path_buf(), scene, subtasks, slots, plan })
    }

    /// The run config's path.
    pub fn run_config_path(&self) -> PathBuf {
        self.dir.join(&self.plan.run_config)
    }

    /// The instruction of `task` (the policy's prompt and the episode's task text).
    pub fn instruction(&self, task: &str) -> &str {
        self.scene.spec.tasks.iter().find(|t| t.id == task).map_or("", |t| t.instruction.as_str())
    }

    /// A fingerprint of what the campaign runs (kind, scene, slots, seed, policy): a
    /// campaign folder refuses to resume under a plan with another one.
    pub fn fingerprint(&self) -> String {
        let what = serde_json::json!({
            "kind": self.plan.kind,
            "scene": self.scene.spec.name,
            "slots": self.slots,
            "seed": self.plan.seed,
            "policy": self.plan.policy,
        });
        let digest = <sha2::Sha256 as sha2::Digest>::digest(what.to_string().as_bytes());
        digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
    }
}

/// The trials of `subtasks` in the plan's order.
fn schedule(plan: &CampaignPlan, subtasks: &[String]) -> Vec<Slot> {
    let mut slots: Vec<Slot> = subtasks
        .iter()
        .flat_map(|t| (0..plan.trials_of(t)).map(move |k| Slot { task: t.clone(), task_trial: k }))
        .collect();
    if plan.order == Order::Shuffled {
        // Fisher-Yates on splitmix64: the same seed, the same order, on every machine.
        let mut state = plan.seed ^ 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        for i in (1..slots.len()).rev() {
            let j = (next() % (i as u64 + 1)) as usize;
            slots.swap(i, j);
        }
    }
    slots
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(extra: &str) -> Result<LoadedPlan> {
        let text = format!("run_config = \"run.toml\"\nscene = \"s1\"\ntrials = 3\n{extra}");
        LoadedPlan::from_toml_str(&text, Path::new("/nowhere"))
    }

    #[test]
    fn blocked_runs_task_after_task_and_shuffled_is_a_seeded_permutation() {
        let p = plan("subtasks = [\"S1-2\", \"S1-1\"]\n[trials_per_task]\n\"S1-1\" = 2\n").unwrap();
        let order: Vec<_> = p.slots.iter().map(|s| (s.task.as_str(), s.task_trial)).collect();
        assert_eq!(order, [("S1-2", 0), ("S1-2", 1), ("S1-2", 2), ("S1-1", 0), ("S1-1", 1)]);
        let a = plan("subtasks = [\"S1-1\", \"S1-2\"]\norder = \"shuffled\"\nseed = 4\n").unwrap();
        let b = plan("subtasks = [\"S1-1\", \"S1-2\"]\norder = \"shuffled\"\nseed = 4\n").unwrap();
        let c = plan("subtasks = [\"S1-1\", \"S1-2\"]\norder = \"shuffled\"\nseed = 5\n").unwrap();
        assert_eq!(a.slots, b.slots);
        assert_ne!(a.slots, c.slots, "another seed, another order");
        let mut sorted = a.slots.clone();
        sorted.sort_by(|x, y| (&x.task, x.task_trial).cmp(&(&y.task, y.task_trial)));
        let blocked = plan("subtasks = [\"S1-1\", \"S1-2\"]\n").unwrap();
        assert_eq!(sorted, blocked.slots, "the same trials");
        assert_ne!(a.fingerprint(), blocked.fingerprint());
    }

    #[test]
    fn the_shipped_example_plan_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/campaign-emulated.toml");
        let p = LoadedPlan::load(&path).unwrap();
        assert_eq!(p.slots.len(), 10);
        assert!(p.run_config_path().exists(), "{}", p.run_config_path().display());
    }

    #[test]
    fn bad_plans_name_the_field() {
        let e = |extra: &str| format!("{:#}", plan(extra).unwrap_err());
        assert!(e("subtasks = [\"S9-9\"]").contains("subtasks[0] = \"S9-9\""), "{}", e("subtasks = [\"S9-9\"]"));
        assert!(e("subtasks = [\"S1-1\", \"S1-1\"]").contains("listed twice"));
        assert!(e("subtasks = [\"S1-1\"]\n[trials_per_task]\n\"S1-2\" = 1").contains("trials_per_task.\"S1-2\""));
        assert!(e("[trials_per_task]\n\"S1-1\" = 0").contains("at least 1"));
        assert!(e("kind = \"teleport\"").contains("kind"));
        assert!(e("trails = 2").contains("trails"), "a misspelt key is an error");
        let every = plan("").unwrap();
        assert_eq!(every.subtasks.len(), every.scene.spec.tasks.len(), "no subtasks: every task of the scene");
    }
}
