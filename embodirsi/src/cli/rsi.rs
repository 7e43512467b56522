//! `embodirsi rsi` and `embodirsi bench rsi`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use learner::advantage::Threshold;
use learner::train::TrainOptions;
use rsi::eval::rollout::RolloutOptions;
use rsi::monitored::MonitoredOptions;
use rsi::rounds::stage::{OtherBuilds, Outcome};
use rsi::rounds::{Collection, Quota, RsiOptions, RsiReport, scaled_schedule};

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
    /// Value-model epochs of R0 (0: no advantage labels, every frame positive).
    #[arg(long, default_value_t = 3)]
    pub(crate) value_epochs: u32,
    /// Value-model epochs of each round after R0, which starts from the previous round's
    /// value model.
    #[arg(long, default_value_t = 2)]
    pub(crate) value_finetune_epochs: u32,
    /// Advantage threshold delta per task as this quantile of its advantages.
    #[arg(long, default_value_t = 0.3)]
    pub(crate) advantage_quantile: f64,
    /// Label with the value model alone; by default a correction's frames are positive and
    /// the policy's frames right before a correction negative (RECAP's rule).
    #[arg(long)]
    pub(crate) value_labels_only: bool,
    /// Keep the stages of --out that another build of embodirsi made. By default a rerun
    /// redoes them (and what follows), since the code that made them may differ; with
    /// this, for a change known to leave them as they are, they are kept and the report
    /// names them under "Provenance".
    #[arg(long)]
    pub(crate) reuse_other_builds: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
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
    /// The static baseline: matched budgets of new p_0 demonstrations only.
    #[arg(long)]
    r#static: bool,
    /// Output folder (r0/ shared, adaptive/ or static/, reports).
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
    /// Output folder (one sub-folder per scene; reused on rerun).
    #[arg(long, default_value = "target/bench-rsi")]
    pub(crate) out: PathBuf,
    #[command(flatten)]
    pub(crate) flags: RsiFlags,
}

fn options(flags: &RsiFlags, out: &Path, rounds: usize, collection: Collection) -> Result<RsiOptions> {
    super::check_seconds("--max-seconds", flags.max_seconds)?;
    if flags.budget_divisor == 0
        || flags.eval_episodes == 0
        || flags.rollout_factor == 0
        || flags.finetune_epochs == 0
        || flags.value_finetune_epochs == 0
    {
        bail!(
            "--budget-divisor, --eval-episodes, --rollout-factor, --finetune-epochs and --value-finetune-epochs must be at least 1"
        );
    }
    if !(0.0..1.0).contains(&flags.advantage_quantile) {
        bail!("--advantage-quantile must lie in [0, 1)");
    }
    let grid = flags.grid.settings()?;
    let rounds_in_schedule = flags.schedule.as_deref().map_or(Ok(3), |s| parse_schedule(s).map(|v| v.len()))?;
    if rounds + 1 > rounds_in_schedule {
        bail!(
            "--rounds: {rounds} is invalid, the schedule has {rounds_in_schedule} rounds (R0 and {} more)",
            rounds_in_schedule - 1
        );
    }
    for (flag, px) in
        [("--collect-image-size", flags.collect_image_size), ("--policy-image-size", flags.policy_image_size)]
    {
        if !(16..=1024).contains(&px) {
            bail!("{flag}: {px} is invalid, expected 16..=1024 px");
        }
    }
    let threads = super::threads(flags.threads)?;
    let station = flags.station.as_deref().map(sim_twin::Station::load).transpose().context("--station")?;
    let arm = match &station {
        Some(s) => s.kind,
        None => sim_twin::ArmKind::from_name(&flags.arm).context("--arm")?,
    };
    Ok(RsiOptions {
        out: out.to_path_buf(),
        arm,
        station: station.clone(),
        rounds,
        collection,
        schedule: match &flags.schedule {
            Some(text) => parse_schedule(text)?,
            None => scaled_schedule(flags.budget_divisor),
        },
        seed: flags.training.seed,
        threads,
        image_size: flags.collect_image_size,
        rollout_factor: flags.rollout_factor,
        alpha: flags.grid.alpha,
        grid,
        monitored: MonitoredOptions {
            rollout: RolloutOptions {
                max_seconds: flags.max_seconds,
                image_size: flags.policy_image_size,
                replan_steps: Some(flags.replan_steps),
                temporal_ensemble: flags.temporal_ensemble.0,
                ..Default::default()
            },
            correction: flags.correction,
            stand_aside: flags.stand_aside,
            watch: flags.watch.watch(|| match &station {
                Some(s) => Ok(s.clone()),
                None => Ok(sim_twin::Station::new(arm)?),
            })?,
            ..Default::default()
        },
        judge: flags.judge.clone(),
        eval_episodes: flags.eval_episodes,
        max_seconds: flags.max_seconds,
        // The station's arm model when a file names it (--arm is then left at its default).
        train: TrainOptions {
            arm: arm.name().to_string(),
            ..super::learn::training_options(&flags.training, threads, 6)?
        },
        finetune_epochs: flags.finetune_epochs,
        value_epochs: flags.value_epochs,
        value_finetune_epochs: flags.value_finetune_epochs,
        threshold: Threshold::Quantile(flags.advantage_quantile),
        intervention_labels: !flags.value_labels_only,
        other_builds: if flags.reuse_other_builds { OtherBuilds::Reuse } else { OtherBuilds::Redo },
    })
}

/// `50+0,100+50,100+100` as quotas.
fn parse_schedule(text: &str) -> Result<Vec<Quota>> {
    let mut out = Vec::new();
    for (k, part) in text.split(',').enumerate() {
        let bad = || anyhow::anyhow!("--schedule: {part:?} (round {k}) is not NEW+RETAINED, e.g. 100+50");
        let (a, b) = part.trim().split_once('+').ok_or_else(bad)?;
        let q =
            Quota { new_demos: a.trim().parse().map_err(|_| bad())?, retained: b.trim().parse().map_err(|_| bad())? };
        if q.new_demos == 0 && q.retained == 0 {
            bail!("--schedule: round {k} adds nothing");
        }
        if k == 0 && (q.retained != 0 || q.new_demos == 0) {
            bail!("--schedule: R0 is demonstrations only (NEW+0 with NEW > 0)");
        }
        out.push(q);
    }
    Ok(out)
}

fn run_one(scene: &sim_twin::Scene, o: &RsiOptions) -> Result<RsiReport> {
    let bar = batch::progress::spinner();
    let label = format!("{} {:?}", scene.spec.name, o.collection);
    bar.set_message(format!("{label}: starting"));
    // Each stage's wall time, so a user sees where a run's minutes go.
    let last = std::cell::Cell::new(std::time::Instant::now());
    let progress = |stage: &str, outcome: &Outcome| {
        let minutes = last.replace(std::time::Instant::now()).elapsed().as_secs_f64() / 60.0;
        bar.suspend(|| eprintln!("{label}: {stage} {outcome} ({minutes:.1} min)"));
    };
    let r = rsi::rounds::run(scene, o, &progress);
    bar.finish_and_clear();
    r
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
    md += &provenance(reports.iter().chain(pairs.iter().flat_map(|(s, a)| [s, a])));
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

/// A note naming the stages that another build made and `--reuse-other-builds` kept
/// (empty when one build made everything), so that a mixed report says so.
fn provenance<'a>(reports: impl Iterator<Item = &'a RsiReport>) -> String {
    let mut lines: Vec<String> = Vec::new();
    for r in reports {
        for round in &r.rounds {
            for s in &round.from_other_builds {
                let line = format!("- {} {:?}: {s}", r.scene, round.collection);
                if !lines.contains(&line) {
                    lines.push(line);
                }
            }
        }
    }
    if lines.is_empty() {
        return String::new();
    }
    format!(
        "\n## Provenance\n\nNot one build's figures: these stages were made by another build of embodirsi and kept \
         (`--reuse-other-builds`); this one is {}.\n\n{}\n",
        rsi::rounds::stage::Build::current(),
        lines.join("\n")
    )
}

pub fn rsi(args: &RsiArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let collection = if args.r#static { Collection::Static } else { Collection::Adaptive };
    let o = options(&args.flags, &args.out, args.rounds, collection)?;
    let report = run_one(&scene, &o)?;
    let md =
        write_reports(&args.out.join(format!("{collection:?}").to_lowercase()), std::slice::from_ref(&report), &[])?;
    emit(&md);
    emit(&format!("reports: {}", args.out.join(format!("{collection:?}").to_lowercase()).display()));
    Ok(true)
}

pub fn bench_rsi(args: &BenchRsiArgs) -> Result<bool> {
    let t0 = std::time::Instant::now();
    let mut adaptive = Vec::new();
    let mut pairs = Vec::new();
    for name in &args.scenes {
        let scene = sim_twin::Scene::load(name).with_context(|| format!("--scenes {name}"))?;
        let dir = args.out.join(&scene.spec.name);
        let a = run_one(&scene, &options(&args.flags, &dir, args.rounds, Collection::Adaptive)?)?;
        let s = run_one(&scene, &options(&args.flags, &dir, args.rounds, Collection::Static)?)?;
        adaptive.push(a.clone());
        pairs.push((s, a));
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

    fn rsi_flags(args: &[&str]) -> RsiFlags {
        let cli = Cli::try_parse_from([&["embodirsi", "rsi"], args].concat()).expect("parses");
        match cli.command {
            Command::Rsi(a) => a.flags,
            other => panic!("parsed as {other:?}"),
        }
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
}
