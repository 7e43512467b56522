//! `embodirsi rsi` and `embodirsi bench rsi`: clients of the supervisor's skill graph
//! (`supervisor::skill`). Their flags make the workflow of the run folder `--out`
//! (`workflow.toml`; it always holds the static baseline's arm, so that `rsi`,
//! `rsi --static` and `bench rsi` share one R0), the supervisor runs it to the arm's
//! last evaluation (`rN/eval`, `static/rN/eval`, or `compare` for `bench rsi`), keeping
//! every skill whose artifact validates and redoing the earliest one that does not, and
//! the rounds' tables are made from the evaluations' reports.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use rsi::rounds::{Quota, RsiReport, scaled_schedule};
use supervisor::spec::{LiveSpec, RoundBudget};
use supervisor::{SkillId, SkillKind, Supervisor, WorkflowSpec};

use super::learn::TrainingFlags;
use super::{EnsembleFlag, emit, parse_ensemble};

/// The RSI loop's settings (shared by `rsi` and `bench rsi`).
#[derive(clap::Args, Debug, Clone)]
pub struct RsiFlags {
    /// Divide the paper's schedule (R0 50, R1 +100 new +50 rollouts, R2 +100 +100 per
    /// subtask) by this (1: the paper's budgets).
    #[arg(long, default_value_t = 10)]
    pub(crate) budget_divisor: usize,
    /// An explicit schedule instead: per round NEW+RETAINED per subtask, R0 first, comma
    /// separated (the paper's: 50+0,100+50,100+100). Overrides --budget-divisor.
    #[arg(long)]
    pub(crate) schedule: Option<String>,
    /// Monitored rollouts per subtask and round, as a multiple of the retained quota.
    #[arg(long, default_value_t = 2)]
    pub(crate) rollout_factor: usize,
    #[command(flatten)]
    pub(crate) grid: super::round::GridFlags,
    /// What a correction provides: continue (the remaining program) or entry-to-grasp.
    #[arg(long, value_enum, default_value_t = rsi::recovery::CorrectionMode::Continue)]
    pub(crate) correction: rsi::recovery::CorrectionMode,
    /// In a correction, the arm that would hold stands aside (up and home on a planned
    /// path, then the rest is planned again) when it is within 1 cm of the object or
    /// blocks every plan. Off by default (docs/results/rsi-loop.md says why).
    #[arg(long)]
    pub(crate) stand_aside: bool,
    /// A VLM judge process for failure attribution (JSON lines on stdin/stdout, see
    /// rsi::monitor::judge); the programmatic attributor otherwise.
    #[arg(long)]
    pub(crate) judge: Option<String>,
    /// Evaluation episodes per subtask and round.
    #[arg(long, default_value_t = 10)]
    pub(crate) eval_episodes: u32,
    /// Episode limit of rollouts and evaluation, simulated s.
    #[arg(long, default_value_t = 20.0)]
    pub(crate) max_seconds: f64,
    /// Camera image side of recorded datasets, px.
    #[arg(long, default_value_t = 96)]
    pub(crate) collect_image_size: usize,
    /// Camera image side the policy sees in rollouts and evaluation, px.
    #[arg(long, default_value_t = 96)]
    pub(crate) policy_image_size: usize,
    /// Policy steps (50 Hz) executed from each chunk before the next request, in rollouts
    /// and evaluations, at most the chunk's length (50: whole chunks; openpi's ALOHA
    /// runtime: 25). 10 with --temporal-ensemble 0.01, as `eval` and `bench learn`.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub(crate) replan_steps: u64,
    /// Temporal ensembling (ACT) of the policy's replies in rollouts and evaluations, or
    /// `off`: each step's target is the mean of every reply's prediction for it, the
    /// older weighted exp(-M) per step more than the newer (ACT: 0.01); cleared after a
    /// correction. Meant with a short --replan-steps.
    #[arg(long, value_name = "M|off", default_value = "0.01", value_parser = parse_ensemble)]
    pub(crate) temporal_ensemble: EnsembleFlag,
    /// Policy epochs of each round after R0, which starts from the previous round's
    /// checkpoint (R0 trains --epochs from scratch).
    #[arg(long, default_value_t = 4)]
    pub(crate) finetune_epochs: u32,
    /// Value-model epochs of each round after R0 on its accumulated data (R1's from
    /// scratch, each later one from the previous round's); the data is then labelled
    /// with advantages and the policy trains on the labelled copy (0: no value model,
    /// every frame positive).
    #[arg(long, default_value_t = 3)]
    pub(crate) value_epochs: u32,
    /// Advantage threshold delta per task as this quantile of its advantages.
    #[arg(long, default_value_t = 0.3)]
    pub(crate) advantage_quantile: f64,
    /// Label with the value model alone; by default a correction's frames are positive and
    /// the policy's frames right before a correction negative (RECAP's rule).
    #[arg(long)]
    pub(crate) value_labels_only: bool,
    /// Worker threads of each skill (default: all cores); a run may resume with another.
    #[arg(long)]
    pub(crate) threads: Option<u32>,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// The station file of a lab's own layout (arm model, mounts, table, home pose,
    /// joint limits; `sim_twin::station::file` documents it), instead of the default
    /// layout of --arm: demonstrations, rollouts and evaluations all run on it.
    #[arg(long, value_name = "FILE", conflicts_with = "arm")]
    pub(crate) station: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) watch: super::WatchFlags,
    #[command(flatten)]
    pub(crate) training: TrainingFlags,
}

#[derive(clap::Args, Debug)]
pub struct RsiArgs {
    /// Scene: s1, s2, s3 or a scene TOML file.
    #[arg(long, default_value = "s3")]
    pub(crate) scene: String,
    /// Rounds after R0.
    #[arg(long, default_value_t = 2)]
    pub(crate) rounds: usize,
    /// The static baseline: matched budgets of new p_0 demonstrations only, from the
    /// same R0 (a run folder holds both arms).
    #[arg(long)]
    r#static: bool,
    /// The run folder: the supervisor's workflow.toml and supervisor.db, each skill's
    /// folder (R0's at the top, rK/ of the loop, static/rK/ of the baseline), and the
    /// rounds' report in adaptive/ or static/. A rerun resumes it; other settings need
    /// another folder.
    #[arg(long, default_value = "target/rsi")]
    pub(crate) out: PathBuf,
    #[command(flatten)]
    pub(crate) flags: RsiFlags,
}

#[derive(clap::Args, Debug)]
pub struct BenchRsiArgs {
    /// Scenes, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "s1,s3")]
    pub(crate) scenes: Vec<String>,
    /// Rounds after R0.
    #[arg(long, default_value_t = 2)]
    pub(crate) rounds: usize,
    /// Output folder (one run folder per scene; reused on rerun).
    #[arg(long, default_value = "target/bench-rsi")]
    pub(crate) out: PathBuf,
    #[command(flatten)]
    pub(crate) flags: RsiFlags,
}

/// Which arm of the comparison a command reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Arm {
    Adaptive,
    Static,
}

impl RsiFlags {
    /// The per-round quotas, R0 first.
    fn schedule(&self) -> Result<Vec<Quota>> {
        match &self.schedule {
            Some(text) => parse_schedule(text),
            None => Ok(scaled_schedule(self.budget_divisor)),
        }
    }

    /// The workflow these flags ask for on `scene` with `rounds` rounds after R0, every
    /// flag checked before anything runs.
    pub(crate) fn workflow(&self, scene: &str, rounds: usize) -> Result<WorkflowSpec> {
        super::check_seconds("--max-seconds", self.max_seconds)?;
        if self.budget_divisor == 0 || self.eval_episodes == 0 || self.rollout_factor == 0 || self.finetune_epochs == 0
        {
            bail!("--budget-divisor, --eval-episodes, --rollout-factor and --finetune-epochs must be at least 1");
        }
        if !(0.0..1.0).contains(&self.advantage_quantile) {
            bail!("--advantage-quantile must lie in [0, 1)");
        }
        self.grid.settings()?;
        let schedule = self.schedule()?;
        if rounds + 1 > schedule.len() {
            bail!(
                "--rounds: {rounds} is invalid, the schedule has {} rounds (R0 and {} more)",
                schedule.len(),
                schedule.len() - 1
            );
        }
        for (flag, px) in
            [("--collect-image-size", self.collect_image_size), ("--policy-image-size", self.policy_image_size)]
        {
            if !(16..=1024).contains(&px) {
                bail!("{flag}: {px} is invalid, expected 16..=1024 px");
            }
        }
        if self.threads == Some(0) {
            bail!("--threads: 0 is invalid, expected at least 1");
        }
        // The checks `train` makes, said now rather than by R0's training job.
        let training = super::learn::training_options(&self.training, 1, R0_EPOCHS)?;
        // The skills' jobs run from wherever the supervisor does: the station by its full path.
        let station = match &self.station {
            Some(file) => Some(
                std::fs::canonicalize(file)
                    .with_context(|| format!("--station {}", file.display()))?
                    .display()
                    .to_string(),
            ),
            None => None,
        };
        let arm = match station {
            Some(_) => None,
            None => Some(sim_twin::ArmKind::from_name(&self.arm).context("--arm")?.name().to_string()),
        };
        let count = |n: usize, flag: &str| u32::try_from(n).with_context(|| format!("{flag}: {n} is too large"));
        let budgets = schedule[1..=rounds]
            .iter()
            .map(|q| {
                Ok(RoundBudget {
                    // A round that keeps none still rolls out, for its attribution.
                    rollouts: count(q.retained.max(1) * self.rollout_factor, "--rollout-factor")?,
                    retain: count(q.retained, "--schedule")?,
                    episodes: count(q.new_demos, "--schedule")?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let pacing = {
            let ensemble = self.temporal_ensemble.0.map_or_else(|| "off".to_string(), |m| m.to_string());
            vec!["--replan-steps".to_string(), self.replan_steps.to_string(), "--temporal-ensemble".into(), ensemble]
        };
        let mut rollout_args = vec!["--correction".to_string(), value_name(&self.correction)];
        rollout_args.extend(pacing.iter().cloned());
        if self.stand_aside {
            rollout_args.push("--stand-aside".into());
        }
        if let Some(judge) = &self.judge {
            rollout_args.extend(["--judge".to_string(), judge.clone()]);
        }
        let g = &self.grid;
        let attribute_args = [
            ("--grid-cells", g.grid_cells.to_string()),
            ("--grid-min-observations", g.grid_min_observations.to_string()),
            ("--grid-min-failures", g.grid_min_failures.to_string()),
            ("--grid-min-confidence", g.grid_min_confidence.to_string()),
        ]
        .into_iter()
        .flat_map(|(flag, value)| [flag.to_string(), value])
        .collect();
        let mut annotate_args = vec!["--quantile".to_string(), self.advantage_quantile.to_string()];
        if self.value_labels_only {
            annotate_args.push("--value-labels-only".into());
        }
        let mut spec = WorkflowSpec::new(scene);
        spec.seed = self.training.seed;
        spec.threads = self.threads;
        spec.arm = arm;
        spec.station = station;
        spec.rounds = count(rounds, "--rounds")?;
        spec.motion.episodes = count(schedule[0].new_demos, "--schedule")?;
        spec.motion.image_size = count(self.collect_image_size, "--collect-image-size")?;
        spec.train.epochs = training.epochs;
        spec.train.image_size = count(self.training.image_size, "--image-size")?;
        spec.train.args = self.training.train_args();
        spec.eval.episodes = self.eval_episodes;
        spec.eval.max_seconds = self.max_seconds;
        spec.eval.image_size = count(self.policy_image_size, "--policy-image-size")?;
        spec.eval.args = pacing;
        let r = &mut spec.round;
        if let Some(first) = budgets.first() {
            (r.rollouts, r.retain, r.episodes) = (first.rollouts, first.retain, first.episodes);
        }
        r.budgets = budgets;
        r.max_seconds = self.max_seconds;
        r.alpha = g.alpha;
        r.epochs = self.finetune_epochs;
        r.value_epochs = self.value_epochs;
        r.rollout_args = rollout_args;
        r.attribute_args = attribute_args;
        r.annotate_args = annotate_args;
        r.static_baseline = true;
        spec.live =
            self.watch.live.then(|| LiveSpec { bind: self.watch.live_bind.to_string(), wait_s: self.watch.live_wait });
        spec.check()?;
        Ok(spec)
    }
}

/// R0's policy epochs when --epochs is not given.
const R0_EPOCHS: u32 = 6;

fn value_name<E: clap::ValueEnum>(e: &E) -> String {
    e.to_possible_value().map(|v| v.get_name().to_string()).unwrap_or_default()
}

/// `50+0,100+50,100+100` as quotas.
fn parse_schedule(text: &str) -> Result<Vec<Quota>> {
    let mut out = Vec::new();
    for (k, part) in text.split(',').enumerate() {
        let bad = || anyhow::anyhow!("--schedule: {part:?} (round {k}) is not NEW+RETAINED, e.g. 100+50");
        let (a, b) = part.trim().split_once('+').ok_or_else(bad)?;
        let q =
            Quota { new_demos: a.trim().parse().map_err(|_| bad())?, retained: b.trim().parse().map_err(|_| bad())? };
        if k == 0 && (q.retained != 0 || q.new_demos == 0) {
            bail!("--schedule: R0 is demonstrations only (NEW+0 with NEW > 0)");
        }
        if k > 0 && q.new_demos == 0 {
            bail!("--schedule: round {k} collects no new demonstration (NEW must be at least 1)");
        }
        out.push(q);
    }
    Ok(out)
}

/// Runs `spec`'s workflow in the run folder `out` to `boundary` (a skill's name),
/// telling stderr of each job; returns the supervisor.
fn run_workflow(spec: &WorkflowSpec, out: &Path, boundary: &str) -> Result<Supervisor> {
    let program = std::env::current_exe().context("the path of this program (the skills' jobs run it)")?;
    let (mut sup, events) = Supervisor::create(out, spec, &program).map_err(|e| match e {
        supervisor::Error::OtherWorkflow { path, field } => anyhow::anyhow!(
            "--out {}: holds a run of other settings ({field} differs; its workflow.toml says which); name another \
             --out, or rerun with the settings it was made with",
            path.display()
        ),
        e => e.into(),
    })?;
    for e in &events {
        eprintln!("{}", super::workflow::describe(e));
    }
    let boundary = sup.skill(boundary)?;
    let t0 = std::time::Instant::now();
    let mut started = std::collections::HashMap::new();
    let plan = sup.run_to(boundary, &mut |e| {
        let line = super::workflow::describe(e);
        match e {
            supervisor::Event::Started(j) => {
                started.insert(j.id, std::time::Instant::now());
                eprintln!("{line}");
            }
            supervisor::Event::Ended(j) => {
                let minutes = started.get(&j.id).map_or(0.0, |t| t.elapsed().as_secs_f64() / 60.0);
                eprintln!("{line} ({minutes:.1} min; {:.1} min so far)", t0.elapsed().as_secs_f64() / 60.0);
            }
            supervisor::Event::Reconciled(..) => eprintln!("{line}"),
        }
    });
    let plan = plan.map_err(|e| match &e {
        // What the skill said last, so that its failure reads here, not only in its log.
        supervisor::Error::SkillFailed { log, .. } => {
            let text = std::fs::read_to_string(log).unwrap_or_default();
            let lines: Vec<&str> =
                text.lines().filter(|l| !l.trim().is_empty() && l.len() <= 300 && !l.starts_with("job-exec")).collect();
            let tail = lines[lines.len().saturating_sub(6)..].join("\n  ");
            anyhow::anyhow!("{e}\n  {tail}")
        }
        _ => e.into(),
    })?;
    let kept = plan.len() - started.len();
    eprintln!("{}: {} skills valid ({} run now, {kept} kept)", out.display(), plan.len(), started.len());
    Ok(sup)
}

/// One arm's rounds, R0 first, from its evaluations' reports (the static arm shares R0).
fn arm_report(sup: &Supervisor, arm: Arm) -> Result<RsiReport> {
    let spec = sup.spec();
    let evals: Vec<SkillId> = (0..=spec.rounds)
        .map(|k| match (k, arm) {
            (0, _) | (_, Arm::Adaptive) => SkillId::of(k, SkillKind::Eval),
            (k, Arm::Static) => SkillId::baseline(k, SkillKind::Eval),
        })
        .collect();
    let paths: Vec<PathBuf> = evals.iter().map(|e| supervisor::skill::report_path_in(sup.run_dir(), *e)).collect();
    let reports = super::report::read_reports(&paths)?;
    let r = &spec.round;
    let added = |k: u32| (r.budget(k).episodes + r.budget(k).retain) as usize;
    let budgets: Vec<usize> =
        (0..=spec.rounds).map(|k| spec.motion.episodes as usize + (1..=k).map(added).sum::<usize>()).collect();
    let (report, _) = super::report::round_records(reports, Vec::new(), &budgets, &paths)?;
    Ok(match arm {
        Arm::Adaptive => report,
        Arm::Static => RsiReport {
            rounds: report
                .rounds
                .into_iter()
                .map(|mut x| {
                    if x.round > 0 {
                        x.collection = rsi::rounds::Collection::Static;
                    }
                    x
                })
                .collect(),
            ..report
        },
    })
}

pub(crate) fn write_reports(out: &Path, reports: &[RsiReport], pairs: &[(RsiReport, RsiReport)]) -> Result<String> {
    let mut md = format!(
        "# RSI in the twin\n\n## Task-level autonomous success (%) per round\n\n{}",
        rsi::report::rounds_table(reports)
    );
    if !pairs.is_empty() {
        md +=
            &format!("\n## Static versus adaptive at matched budgets (%)\n\n{}", rsi::report::comparison_table(pairs));
    }
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("report.md"), &md)?;
    let json = serde_json::json!({
        "reports": reports,
        "comparisons": rsi::report::comparisons(pairs),
    });
    std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&json)?)?;
    rsi::report::plot(reports, &out.join("report.png"))?;
    Ok(md)
}

pub fn rsi(args: &RsiArgs) -> Result<bool> {
    let spec = args.flags.workflow(&args.scene, args.rounds)?;
    let arm = if args.r#static { Arm::Static } else { Arm::Adaptive };
    let boundary = match (args.rounds, arm) {
        (0, _) => "eval".to_string(),
        (k, Arm::Adaptive) => format!("r{k}/eval"),
        (k, Arm::Static) => format!("static/r{k}/eval"),
    };
    let sup = run_workflow(&spec, &args.out, &boundary)?;
    let report = arm_report(&sup, arm)?;
    let dir = args.out.join(if arm == Arm::Static { "static" } else { "adaptive" });
    let md = write_reports(&dir, std::slice::from_ref(&report), &[])?;
    emit(&md);
    emit(&format!("reports: {}", dir.display()));
    Ok(true)
}

pub fn bench_rsi(args: &BenchRsiArgs) -> Result<bool> {
    if args.rounds == 0 {
        bail!("--rounds: 0 is invalid, the comparison needs a round after R0");
    }
    let t0 = std::time::Instant::now();
    let mut adaptive = Vec::new();
    let mut pairs = Vec::new();
    for name in &args.scenes {
        let scene = sim_twin::Scene::load(name).with_context(|| format!("--scenes {name}"))?;
        let spec = args.flags.workflow(name, args.rounds)?;
        let sup = run_workflow(&spec, &args.out.join(&scene.spec.name), "compare")?;
        let a = arm_report(&sup, Arm::Adaptive)?;
        adaptive.push(a.clone());
        pairs.push((arm_report(&sup, Arm::Static)?, a));
    }
    let md = write_reports(&args.out, &adaptive, &pairs)?;
    emit(&md);
    let budgets = match &args.flags.schedule {
        Some(text) => format!("the schedule {text} (new+retained per subtask and round)"),
        None => format!("the paper's divided by {} per subtask", args.flags.budget_divisor),
    };
    emit(&format!(
        "budgets: {budgets}; {} evaluation episodes per subtask; {:.1} min wall; reports in {}",
        args.flags.eval_episodes,
        t0.elapsed().as_secs_f64() / 60.0,
        args.out.display()
    ));
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Cli, Command};
    use clap::Parser;

    fn rsi_args(args: &[&str]) -> RsiArgs {
        let cli = Cli::try_parse_from([&["embodirsi", "rsi"], args].concat()).expect("parses");
        match cli.command {
            Command::Rsi(a) => a,
            other => panic!("parsed as {other:?}"),
        }
    }

    fn rsi_flags(args: &[&str]) -> RsiFlags {
        rsi_args(args).flags
    }

    #[test]
    fn the_loop_re_asks_every_10_steps_unless_told_otherwise() {
        assert_eq!(rsi_flags(&[]).replan_steps, 10);
        assert_eq!(rsi_flags(&["--replan-steps", "50"]).replan_steps, 50);
        assert!(Cli::try_parse_from(["embodirsi", "rsi", "--replan-steps", "0"]).is_err());
    }

    #[test]
    fn temporal_ensembling_is_a_decay_or_off() {
        assert_eq!(rsi_flags(&[]).temporal_ensemble, EnsembleFlag(Some(0.01)));
        assert_eq!(rsi_flags(&["--temporal-ensemble", "off"]).temporal_ensemble, EnsembleFlag(None));
        assert_eq!(rsi_flags(&["--temporal-ensemble", "0.02"]).temporal_ensemble, EnsembleFlag(Some(0.02)));
        for bad in ["-0.1", "nan", "soon"] {
            let e = Cli::try_parse_from(["embodirsi", "rsi", &format!("--temporal-ensemble={bad}")]).unwrap_err();
            assert!(e.to_string().contains("expected `off` or a decay"), "{bad}: {e}");
        }
        let cli = Cli::try_parse_from(["embodirsi", "bench", "learn"]).expect("parses");
        let text = format!("{:?}", cli.command);
        assert!(text.contains("replan_steps: 10") && text.contains("EnsembleFlag(Some(0.01))"), "{text}");
        let cli = Cli::try_parse_from(["embodirsi", "bench", "learn", "--temporal-ensemble", "off"]).expect("parses");
        assert!(format!("{:?}", cli.command).contains("EnsembleFlag(None)"));
    }

    /// The value of `flag` in `argv`.
    fn value<'a>(argv: &'a [String], flag: &str) -> Option<&'a str> {
        argv.windows(2).find(|w| w[0] == flag).map(|w| w[1].as_str())
    }

    #[test]
    fn the_flags_become_the_workflow_of_the_papers_schedule_with_both_arms() {
        let flags = rsi_flags(&["--budget-divisor", "10", "--judge", "my-vlm", "--stand-aside", "--grid-cells", "4"]);
        let spec = flags.workflow("s3", 2).unwrap();
        // The paper's 50+0, 100+50, 100+100 divided by 10; two rollouts per kept one.
        assert_eq!(spec.motion.episodes, 5);
        let b = |k| spec.round.budget(k);
        assert_eq!((b(1).episodes, b(1).retain, b(1).rollouts), (10, 5, 10));
        assert_eq!((b(2).episodes, b(2).retain, b(2).rollouts), (10, 10, 20));
        assert!(spec.round.static_baseline);
        assert_eq!(spec.train.epochs, R0_EPOCHS);
        assert_eq!(spec.round.epochs, 4);
        assert_eq!(value(&spec.round.rollout_args, "--judge"), Some("my-vlm"));
        assert!(spec.round.rollout_args.iter().any(|a| a == "--stand-aside"));
        assert_eq!(value(&spec.round.attribute_args, "--grid-cells"), Some("4"));
        assert_eq!(value(&spec.round.annotate_args, "--quantile"), Some("0.3"));
        assert_eq!(value(&spec.eval.args, "--temporal-ensemble"), Some("0.01"));
        let skills = supervisor::skill::workflow(&spec, Path::new("/run")).unwrap();
        let named = |n: &str| skills.iter().find(|s| s.id.name() == n).unwrap_or_else(|| panic!("{n}"));
        assert_eq!(value(&named("r2/rollouts").argv, "--per-task"), Some("20"));
        assert_eq!(value(&named("static/r2/motion").argv, "--episodes"), Some("20"));
        assert_eq!(value(&named("compare").argv, "--budgets"), Some("5,20,40"));
        assert_eq!(value(&named("train").argv, "--arm"), Some("piper"));
        // The same flags make the same workflow: a rerun resumes the folder.
        assert_eq!(flags.workflow("s3", 2).unwrap(), spec);
    }

    #[test]
    fn bad_flags_are_refused_before_anything_runs() {
        for (args, says) in [
            (&["--schedule", "5+1"][..], "R0 is demonstrations only"),
            (&["--schedule", "5+0,0+3"][..], "collects no new demonstration"),
            (&["--rounds", "3"][..], "the schedule has 3 rounds"),
            (&["--collect-image-size", "8"][..], "--collect-image-size"),
            (&["--advantage-quantile", "1.5"][..], "--advantage-quantile"),
            (&["--grid-cells", "0"][..], "--grid-cells"),
            (&["--image-size", "30"][..], "--image-size"),
            (&["--station", "/no/such/station.toml"][..], "--station"),
        ] {
            let a = rsi_args(args);
            let e = a.flags.workflow(&a.scene, a.rounds).unwrap_err();
            assert!(format!("{e:#}").contains(says), "{args:?}: {e:#}");
        }
    }

    #[test]
    fn the_training_flags_reach_the_train_skill_as_they_were_given() {
        use crate::cli::learn::TrainArgs;
        let given = ["--batch", "32", "--lr", "0.0005", "--object-head", "--teacher-poses", "--pose-noise", "0.2"];
        let given =
            [&given[..], &["--state-noise", "0.1", "--encoder", "per-camera", "--shift-cameras", "wrist"]].concat();
        let flags = rsi_flags(&given).training;
        let argv = [&["embodirsi", "train", "--dataset", "d", "--out", "o"][..], &[]].concat();
        let args: Vec<String> = argv.iter().map(|s| s.to_string()).chain(flags.train_args()).collect();
        let cli = Cli::try_parse_from(&args).expect("the skill's argv parses");
        let Command::Train(TrainArgs { training, .. }) = cli.command else { panic!("not train") };
        assert_eq!(format!("{training:?}"), format!("{flags:?}"));
    }
}
