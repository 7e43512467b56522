//! The workflow a run folder holds: the goal (a scene, its subtasks, the budgets) and
//! the execution backend of each skill, as `workflow.toml`. It is fixed when the run
//! folder is made; a run folder asked for another workflow is refused, never mixed.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The scene-to-policy workflow of one run folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WorkflowSpec {
    /// Scene: `s1`, `s2`, `s3` or a scene TOML file.
    pub scene: String,
    /// Only this subtask (e.g. `S3-2`); every subtask of the scene when absent.
    #[serde(default)]
    pub task: Option<String>,
    /// Seed of the scene check's, the collection's, the training's and the evaluation's
    /// streams.
    #[serde(default)]
    pub seed: u64,
    /// Worker threads each skill may use (default: all cores). Results do not depend on it.
    #[serde(default)]
    pub threads: Option<u32>,
    /// Arm model of the default station layout: `piper` (default) or `vx300s`.
    #[serde(default)]
    pub arm: Option<String>,
    /// A lab's station file (arm model, mounts, table, home pose, joint limits;
    /// `sim_twin::station::file` documents it) instead of the default layout: every
    /// skill that plans, simulates or trains on the arms gets it.
    #[serde(default)]
    pub station: Option<String>,
    /// RSI rounds after R0 (paper Algorithm alg:evolution): each rolls the previous
    /// round's policy out under the monitor, attributes the failures, collects new
    /// demonstrations under the adapted distribution, accumulates the data, trains and
    /// evaluates. 0: R0 alone (scene, motion, train, eval).
    #[serde(default)]
    pub rounds: u32,
    /// A running job that wrote nothing to its log and whose processes (the skill and a
    /// policy server it started) used under 1 % of a core for this long is stalled: the
    /// supervisor stops it (SIGTERM, then SIGKILL) and fails it, naming why, instead of
    /// waiting on it forever. 0: never. A Ray job counts its driver only: raise it above
    /// the longest shard when the driver prints nothing between shards.
    #[serde(default = "thirty_minutes")]
    pub stall_minutes: f64,
    /// The `scene` skill.
    #[serde(default)]
    pub scene_check: SceneCheckSpec,
    /// The `motion` skill: validated demonstrations.
    #[serde(default)]
    pub motion: MotionSpec,
    /// The `train` skill.
    #[serde(default)]
    pub train: TrainSpec,
    /// The `eval` skill.
    #[serde(default)]
    pub eval: EvalSpec,
    /// The budgets of every round after R0.
    #[serde(default)]
    pub round: RoundSpec,
    /// Shards of the collection, rollout and evaluation skills on a cluster; on this
    /// machine, in one process each, when absent.
    #[serde(default)]
    pub cluster: Option<ClusterSpec>,
    /// A live view for Foxglove of the monitored rollouts and the evaluations, one
    /// episode at a time (`--live`); none when absent. Like `threads` it changes how a
    /// run is watched, not what it makes: a run folder may be resumed with it changed.
    #[serde(default)]
    pub live: Option<LiveSpec>,
}

/// The live view of the `rollouts` and `eval` skills (their `--live` flags).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LiveSpec {
    /// The Foxglove WebSocket address (loopback unless on purpose).
    pub bind: String,
    /// Seconds the first episode shown waits for a client to connect.
    #[serde(default)]
    pub wait_s: f64,
}

/// A cluster backend for the skills that shard (`motion`, `rollouts`, `eval`): each such
/// job runs the Ray driver (`python -m embodirsi.ray`), which runs the skill's command as
/// `shards` Ray tasks, retries a shard whose worker died, and merges them into the
/// skill's output, the one-process artifact.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ClusterSpec {
    /// `ray` (the only backend the supervisor drives; `embodirsi cluster slurm|k8s`
    /// writes a stage's job scripts for the others).
    pub backend: String,
    /// Shards of each skill (a collection shards by subtask: at most one per subtask).
    pub shards: u32,
    /// CPUs of each shard (its `--threads`).
    #[serde(default = "one_cpu")]
    pub cpus: u32,
    /// The Ray cluster's address (`auto`: the one running here); a local Ray instance
    /// for the job when absent.
    #[serde(default)]
    pub address: Option<String>,
    /// The Python interpreter that has the `embodirsi` package with its `ray` extra.
    #[serde(default = "python3")]
    pub python: String,
    /// The kinds of skill that shard: any of `motion`, `rollouts`, `eval` (default: all).
    #[serde(default = "sharded_kinds")]
    pub skills: Vec<String>,
}

fn thirty_minutes() -> f64 {
    30.0
}

fn one_cpu() -> u32 {
    1
}

fn python3() -> String {
    "python3".into()
}

fn sharded_kinds() -> Vec<String> {
    ["motion", "rollouts", "eval"].map(String::from).to_vec()
}

/// The kinds of skill a cluster can shard.
pub const SHARDED_KINDS: [&str; 3] = ["motion", "rollouts", "eval"];

/// Settings of the rounds after R0 (the same for each).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
// A field left out keeps its default.
#[serde(deny_unknown_fields, default)]
pub struct RoundSpec {
    /// Monitored rollouts per subtask (`embodirsi rollouts`), of the previous round's
    /// policy, with Collaborative Error Correction.
    pub rollouts: u32,
    /// Successful rollouts (corrected ones included) kept per subtask, at most
    /// (`D_k^roll`).
    pub retain: u32,
    /// Give up on a rollout after this many simulated seconds.
    pub max_seconds: f64,
    /// New demonstrations per subtask under the adapted distribution (`D_k^new`).
    pub episodes: u32,
    /// Mixture weight alpha of the adapted distribution (eq. collection_distribution).
    pub alpha: f64,
    /// Per-round budgets instead of `rollouts`, `retain` and `episodes` for every round:
    /// one entry per round after R0, R1 first (the paper's table si-tab:data_schedule
    /// grows them: R1 100 new + 50 kept, R2 100 + 100). Empty: every round alike.
    #[serde(default)]
    pub budgets: Vec<RoundBudget>,
    /// Epochs of the built-in learner, starting from the previous round's checkpoint. An
    /// external trainer gets them as `{epochs}` and trains on the accumulated data.
    pub epochs: u32,
    /// Epochs of the value model (eq. td_advantage) on the accumulated data, from the
    /// previous round's value model after round 1; the data is then annotated with
    /// advantage labels (`embodirsi annotate`) and the policy trains on the labelled
    /// copy. 0: no value model, every frame positive.
    pub value_epochs: u32,
    /// Further `embodirsi annotate` flags (`--quantile`, `--value-labels-only`).
    #[serde(default)]
    pub annotate_args: Vec<String>,
    /// Further `embodirsi rollouts` flags (e.g. `--judge CMD`, `--correction`).
    #[serde(default)]
    pub rollout_args: Vec<String>,
    /// Further `embodirsi attribute` flags (the grid's thresholds).
    #[serde(default)]
    pub attribute_args: Vec<String>,
    /// Also run the paper's static baseline beside the RSI loop: from the same R0, each
    /// of its rounds (`static/rK/...`) spends the same budget, `episodes + retain` per
    /// subtask, on new demonstrations from the initial distribution, with no rollouts
    /// or attribution; it accumulates, trains and is evaluated as the loop is, on the
    /// same resets, and `compare` pairs the two arms round by round.
    #[serde(default)]
    pub static_baseline: bool,
}

/// What one round after R0 adds per subtask.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RoundBudget {
    /// Monitored rollouts of the previous round's policy.
    pub rollouts: u32,
    /// Successful rollouts kept, at most (`D_k^roll`).
    pub retain: u32,
    /// New demonstrations under the adapted distribution (`D_k^new`).
    pub episodes: u32,
}

impl RoundSpec {
    /// Round `k`'s budget (`k` >= 1): its entry of `budgets`, or the shared one.
    pub fn budget(&self, k: u32) -> RoundBudget {
        let shared = RoundBudget { rollouts: self.rollouts, retain: self.retain, episodes: self.episodes };
        k.checked_sub(1).and_then(|i| self.budgets.get(i as usize).copied()).unwrap_or(shared)
    }
}

impl Default for RoundSpec {
    fn default() -> Self {
        Self {
            rollouts: 20,
            retain: 10,
            max_seconds: 20.0,
            episodes: 100,
            alpha: 0.5,
            budgets: Vec::new(),
            epochs: 4,
            value_epochs: 2,
            annotate_args: Vec::new(),
            rollout_args: Vec::new(),
            attribute_args: Vec::new(),
            static_baseline: false,
        }
    }
}

/// Settings of the `scene` skill (`embodirsi scene check`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
// A field left out keeps its default.
#[serde(deny_unknown_fields, default)]
pub struct SceneCheckSpec {
    /// Attempts per subtask.
    pub attempts: u32,
    /// Side of the camera views written, px.
    pub image_size: u32,
}

impl Default for SceneCheckSpec {
    fn default() -> Self {
        Self { attempts: 3, image_size: 224 }
    }
}

/// Settings of the `motion` skill (`embodirsi collect`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
// A field left out keeps its default.
#[serde(deny_unknown_fields, default)]
pub struct MotionSpec {
    /// Accepted demonstrations per subtask.
    pub episodes: u32,
    /// Side of the recorded camera images, px.
    pub image_size: u32,
}

impl Default for MotionSpec {
    fn default() -> Self {
        Self { episodes: 50, image_size: 224 }
    }
}

/// Settings and backend of the `train` skill.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
// A field left out keeps its default.
#[serde(deny_unknown_fields, default)]
pub struct TrainSpec {
    /// Epochs of the built-in learner.
    pub epochs: u32,
    /// Side of the network input, px.
    pub image_size: u32,
    /// Further `embodirsi train` flags (built-in backend only).
    #[serde(default)]
    pub args: Vec<String>,
    /// An external training command instead of the built-in learner, as argv with
    /// `{dataset}` (the demonstrations' LeRobot v3.0 folder), `{out}` (the checkpoint
    /// folder to write), `{epochs}` and `{seed}` replaced (e.g. an openpi or LeRobot
    /// training script). Its checkpoint must be one `eval`'s policy can serve.
    #[serde(default)]
    pub command: Option<Vec<String>>,
    /// With `command`: argv appended in the rounds after R0, with `{init}` replaced by
    /// the previous round's checkpoint (e.g. `["--init", "{init}"]`), for a trainer that
    /// continues from it as the paper's rounds do; without it each round trains from the
    /// trainer's own starting point on the accumulated data.
    #[serde(default)]
    pub init_args: Vec<String>,
}

impl Default for TrainSpec {
    fn default() -> Self {
        Self { epochs: 20, image_size: 48, args: Vec::new(), command: None, init_args: Vec::new() }
    }
}

/// Settings and backend of the `eval` skill.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
// A field left out keeps its default.
#[serde(deny_unknown_fields, default)]
pub struct EvalSpec {
    /// Episodes per subtask.
    pub episodes: u32,
    /// Give up on an episode after this many simulated seconds.
    pub max_seconds: f64,
    /// Camera image side, px.
    pub image_size: u32,
    /// Further `embodirsi eval` flags (e.g. `--replan-steps 10 --temporal-ensemble 0.01`,
    /// which a remote policy otherwise does not get).
    #[serde(default)]
    pub args: Vec<String>,
    /// A policy server to evaluate through instead of loading the checkpoint in
    /// process: argv that serves `{checkpoint}` on `{port}` (an openpi websocket
    /// server; `embodirsi serve-policy` for the built-in learner's). The supervisor starts
    /// it for the skill, evaluates `ws://127.0.0.1:{port}`, and stops it.
    #[serde(default)]
    pub policy_server: Option<Vec<String>>,
}

impl Default for EvalSpec {
    fn default() -> Self {
        Self { episodes: 50, max_seconds: 20.0, image_size: 224, args: Vec::new(), policy_server: None }
    }
}

impl WorkflowSpec {
    /// A workflow of `scene` with the default budgets.
    pub fn new(scene: &str) -> Self {
        Self {
            scene: scene.into(),
            task: None,
            seed: 0,
            threads: None,
            arm: None,
            station: None,
            rounds: 0,
            stall_minutes: thirty_minutes(),
            scene_check: SceneCheckSpec::default(),
            motion: MotionSpec::default(),
            train: TrainSpec::default(),
            eval: EvalSpec::default(),
            round: RoundSpec::default(),
            cluster: None,
            live: None,
        }
    }

    /// Parses `workflow.toml` text and checks every field (`path` names it in errors).
    pub fn from_toml(text: &str, path: &Path) -> Result<Self> {
        let spec: Self = toml::from_str(text)
            .map_err(|e| Error::InvalidSpec { field: format!("{}", path.display()), reason: e.to_string() })?;
        spec.check()?;
        Ok(spec)
    }

    /// The spec as `workflow.toml` text.
    pub fn to_toml(&self) -> String {
        // A plain record of strings, numbers and sequences always serializes.
        toml::to_string(self).unwrap_or_default()
    }

    /// Checks every field's range, and that the scene compiles and has the subtask.
    pub fn check(&self) -> Result<()> {
        let bad = |field: &str, reason: String| Err(Error::InvalidSpec { field: field.into(), reason });
        self.tasks()?;
        if !(1..=100).contains(&self.scene_check.attempts) {
            return bad("scene_check.attempts", format!("{} is not in 1..=100", self.scene_check.attempts));
        }
        for (field, px) in [
            ("scene_check.image_size", self.scene_check.image_size),
            ("motion.image_size", self.motion.image_size),
            ("train.image_size", self.train.image_size),
            ("eval.image_size", self.eval.image_size),
        ] {
            if !(16..=1024).contains(&px) {
                return bad(field, format!("{px} px is not in 16..=1024"));
            }
        }
        if !(1..=100_000).contains(&self.motion.episodes) {
            return bad("motion.episodes", format!("{} is not in 1..=100000", self.motion.episodes));
        }
        if !(1..=10_000).contains(&self.train.epochs) {
            return bad("train.epochs", format!("{} is not in 1..=10000", self.train.epochs));
        }
        if !(1..=100_000).contains(&self.eval.episodes) {
            return bad("eval.episodes", format!("{} is not in 1..=100000", self.eval.episodes));
        }
        if !(self.eval.max_seconds > 0.0 && self.eval.max_seconds <= 600.0) {
            return bad("eval.max_seconds", format!("{} s is not in (0, 600]", self.eval.max_seconds));
        }
        let r = &self.round;
        if self.rounds > 10 {
            return bad("rounds", format!("{} is not in 0..=10", self.rounds));
        }
        if !r.budgets.is_empty() && r.budgets.len() != self.rounds as usize {
            return bad(
                "round.budgets",
                format!("{} entries for {} rounds after R0: one per round, or none", r.budgets.len(), self.rounds),
            );
        }
        for k in 1..=self.rounds.max(1) {
            let b = r.budget(k);
            let field = |name: &str| match r.budgets.is_empty() {
                true => format!("round.{name}"),
                false => format!("round.budgets[{}].{name}", k - 1),
            };
            for (name, n) in [("rollouts", b.rollouts), ("episodes", b.episodes)] {
                if !(1..=100_000).contains(&n) {
                    return bad(&field(name), format!("{n} is not in 1..=100000"));
                }
            }
            if b.retain > b.rollouts {
                return bad(&field("retain"), format!("{} is more than its rollouts ({})", b.retain, b.rollouts));
            }
        }
        if !(1..=100_000).contains(&r.epochs) {
            return bad("round.epochs", format!("{} is not in 1..=100000", r.epochs));
        }
        if r.value_epochs > 10_000 {
            return bad("round.value_epochs", format!("{} is not in 0..=10000", r.value_epochs));
        }
        if !(0.0..=1.0).contains(&r.alpha) {
            return bad("round.alpha", format!("{} is not a weight in [0, 1]", r.alpha));
        }
        if !(r.max_seconds > 0.0 && r.max_seconds <= 600.0) {
            return bad("round.max_seconds", format!("{} s is not in (0, 600]", r.max_seconds));
        }
        if let Some(c) = &self.cluster {
            self.check_cluster(c)?;
        }
        if !(self.stall_minutes >= 0.0 && self.stall_minutes <= 10_080.0) {
            return bad("stall_minutes", format!("{} is not in 0..=10080 (a week; 0: never)", self.stall_minutes));
        }
        if self.threads == Some(0) {
            return bad("threads", "0 threads".into());
        }
        self.station()?;
        if let Some(live) = &self.live {
            if live.bind.parse::<std::net::SocketAddr>().is_err() {
                return bad("live.bind", format!("{:?} is not an address (e.g. 127.0.0.1:8765)", live.bind));
            }
            if !(live.wait_s.is_finite() && (0.0..=3600.0).contains(&live.wait_s)) {
                return bad("live.wait_s", format!("{} s is not in 0..=3600", live.wait_s));
            }
        }
        for (field, argv) in [("train.command", &self.train.command), ("eval.policy_server", &self.eval.policy_server)]
        {
            if argv.as_ref().is_some_and(|a| a.is_empty() || a[0].is_empty()) {
                return bad(field, "an empty command".into());
            }
        }
        if !self.train.init_args.is_empty() && self.train.command.is_none() {
            return bad(
                "train.init_args",
                "is for an external train.command (the built-in learner gets --init)".into(),
            );
        }
        if let Some(server) = &self.eval.policy_server
            && !server.iter().any(|a| a.contains("{port}"))
        {
            return bad("eval.policy_server", "names no {port} to serve on".into());
        }
        Ok(())
    }

    fn check_cluster(&self, c: &ClusterSpec) -> Result<()> {
        let bad = |field: &str, reason: String| Err(Error::InvalidSpec { field: field.into(), reason });
        if c.backend != "ray" {
            return bad("cluster.backend", format!("{:?} is not a backend the supervisor drives (ray)", c.backend));
        }
        if !(1..=10_000).contains(&c.shards) {
            return bad("cluster.shards", format!("{} is not in 1..=10000", c.shards));
        }
        if !(1..=1024).contains(&c.cpus) {
            return bad("cluster.cpus", format!("{} is not in 1..=1024", c.cpus));
        }
        if c.python.is_empty() {
            return bad("cluster.python", "an empty interpreter".into());
        }
        if let Some(k) = c.skills.iter().find(|k| !SHARDED_KINDS.contains(&k.as_str())) {
            return bad("cluster.skills", format!("{k:?} does not shard; the kinds that do are {SHARDED_KINDS:?}"));
        }
        let tasks = self.tasks()?.len();
        if c.skills.iter().any(|k| k == "motion") && c.shards as usize > tasks {
            return bad(
                "cluster.shards",
                format!("{} shards of `motion`, which shards by subtask: the workflow has {tasks}", c.shards),
            );
        }
        if self.eval.policy_server.is_some() && c.skills.iter().any(|k| k == "rollouts" || k == "eval") {
            return bad(
                "cluster.skills",
                "eval.policy_server serves on this machine only; shard `rollouts` and `eval` with the built-in checkpoint"
                    .into(),
            );
        }
        Ok(())
    }

    /// The station the skills run on: the `station` file, or the default layout of `arm`.
    pub fn station(&self) -> Result<sim_twin::Station> {
        let bad = |field: &str, reason: String| Error::InvalidSpec { field: field.into(), reason };
        match (&self.station, &self.arm) {
            (Some(_), Some(_)) => {
                Err(bad("arm", "a station file names its arm model: give one of arm and station".into()))
            }
            (Some(file), None) => {
                sim_twin::Station::load(Path::new(file)).map_err(|e| bad("station", format!("{e:#}")))
            }
            (None, arm) => {
                let kind = sim_twin::ArmKind::from_name(arm.as_deref().unwrap_or("piper"))
                    .map_err(|e| bad("arm", format!("{e:#}")))?;
                sim_twin::Station::new(kind).map_err(|e| bad("arm", format!("{e:#}")))
            }
        }
    }

    /// The spec without what may change when a run folder is resumed (`threads`,
    /// `live`): two specs of one workflow compare equal here.
    pub fn identity(&self) -> WorkflowSpec {
        WorkflowSpec { threads: None, live: None, ..self.clone() }
    }

    /// The `--live` flags of the skills that show episodes, when the spec asks for them.
    pub fn live_args(&self) -> Vec<String> {
        match &self.live {
            Some(l) => {
                vec!["--live".into(), "--live-bind".into(), l.bind.clone(), "--live-wait".into(), l.wait_s.to_string()]
            }
            None => Vec::new(),
        }
    }

    /// The `--arm` / `--station` flags of the skills that take them.
    pub fn station_args(&self) -> Vec<String> {
        match (&self.station, &self.arm) {
            (Some(file), _) => vec!["--station".into(), file.clone()],
            (None, Some(arm)) => vec!["--arm".into(), arm.clone()],
            (None, None) => Vec::new(),
        }
    }

    /// The arm model's name (`piper`, `vx300s`): the station file's, or `arm`'s.
    pub fn arm_name(&self) -> Result<String> {
        Ok(self.station()?.kind.name().to_string())
    }

    /// The instructions of the subtasks the workflow covers, in the scene's order.
    pub fn instructions(&self) -> Result<Vec<String>> {
        let scene = sim_twin::Scene::load(&self.scene)
            .map_err(|e| Error::InvalidSpec { field: "scene".into(), reason: e.to_string() })?;
        let tasks = self.tasks()?;
        Ok(scene.spec.tasks.iter().filter(|t| tasks.contains(&t.id)).map(|t| t.instruction.clone()).collect())
    }

    /// The subtasks the workflow covers, in the scene's order.
    pub fn tasks(&self) -> Result<Vec<String>> {
        let scene = sim_twin::Scene::load(&self.scene)
            .map_err(|e| Error::InvalidSpec { field: "scene".into(), reason: e.to_string() })?;
        Ok(match &self.task {
            Some(t) => vec![
                scene
                    .task(t)
                    .map_err(|e| Error::InvalidSpec { field: "task".into(), reason: e.to_string() })?
                    .id
                    .clone(),
            ],
            None => scene.spec.tasks.iter().map(|t| t.id.clone()).collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spec_reads_back_what_it_wrote_and_checks_its_fields() {
        let mut spec = WorkflowSpec::new("s3");
        spec.task = Some("S3-2".into());
        let back = WorkflowSpec::from_toml(&spec.to_toml(), Path::new("workflow.toml")).unwrap();
        assert_eq!(back, spec);
        assert_eq!(back.tasks().unwrap(), ["S3-2"]);

        spec.train.epochs = 0;
        match spec.check() {
            Err(Error::InvalidSpec { field, .. }) => assert_eq!(field, "train.epochs"),
            other => panic!("{other:?}"),
        }
        spec.train.epochs = 1;
        spec.task = Some("S9-9".into());
        assert!(matches!(spec.check(), Err(Error::InvalidSpec { field, .. }) if field == "task"));
        let unknown = "scene = \"s3\"\nbogus = 1\n";
        assert!(WorkflowSpec::from_toml(unknown, Path::new("w.toml")).is_err());
    }

    fn field_of(spec: &WorkflowSpec) -> String {
        match spec.check() {
            Err(Error::InvalidSpec { field, .. }) => field,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn per_round_budgets_are_one_per_round_each_checked_by_its_index() {
        let mut spec = WorkflowSpec::new("s3");
        spec.rounds = 2;
        let b = |rollouts, retain, episodes| RoundBudget { rollouts, retain, episodes };
        spec.round.budgets = vec![b(10, 5, 10)];
        assert_eq!(field_of(&spec), "round.budgets");
        spec.round.budgets = vec![b(10, 5, 10), b(20, 30, 10)];
        assert_eq!(field_of(&spec), "round.budgets[1].retain");
        spec.round.budgets[1] = b(20, 10, 10);
        spec.check().unwrap();
        assert_eq!(spec.round.budget(1), b(10, 5, 10));
        assert_eq!(spec.round.budget(2), b(20, 10, 10));
        spec.round.budgets.clear();
        assert_eq!(spec.round.budget(2), b(20, 10, 100));
    }

    #[test]
    fn the_station_is_a_file_or_an_arm_model_and_the_live_view_an_address() {
        let mut spec = WorkflowSpec::new("s3");
        assert!(spec.station_args().is_empty());
        assert_eq!(spec.arm_name().unwrap(), "piper");
        spec.arm = Some("vx300s".into());
        assert_eq!(spec.station_args(), ["--arm", "vx300s"]);
        assert_eq!(spec.arm_name().unwrap(), "vx300s");
        spec.arm = Some("ur5".into());
        assert_eq!(field_of(&spec), "arm");
        spec.arm = Some("piper".into());
        spec.station = Some("/no/such/station.toml".into());
        assert_eq!(field_of(&spec), "arm");
        spec.arm = None;
        assert_eq!(field_of(&spec), "station");
        spec.station = None;
        spec.live = Some(LiveSpec { bind: "localhost".into(), wait_s: 0.0 });
        assert_eq!(field_of(&spec), "live.bind");
        spec.live = Some(LiveSpec { bind: "127.0.0.1:8765".into(), wait_s: 5.0 });
        spec.check().unwrap();
        assert_eq!(spec.live_args(), ["--live", "--live-bind", "127.0.0.1:8765", "--live-wait", "5"]);
        // How a run is watched and how many threads it uses are not the workflow.
        let plain = WorkflowSpec::new("s3");
        assert_eq!(WorkflowSpec { threads: Some(3), ..spec.clone() }.identity(), plain.identity());
        spec.seed = 1;
        assert_ne!(spec.identity(), plain.identity());
    }
}
