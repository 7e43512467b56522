//! `embodirsi rsi` and `embodirsi bench rsi`.

use std::path::Path;

use anyhow::{Context, Result, bail};
use learner::advantage::Threshold;
use rsi::attribution::grid::GridSettings;
use rsi::eval::rollout::RolloutOptions;
use rsi::monitored::MonitoredOptions;
use rsi::rounds::stage::{OtherBuilds, Outcome};
use rsi::rounds::{Collection, Quota, RsiOptions, RsiReport, scaled_schedule};

use super::emit;
use crate::{BenchRsiArgs, RsiArgs, RsiFlags};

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
    if !(0.0..=1.0).contains(&flags.alpha) || !(0.0..1.0).contains(&flags.advantage_quantile) {
        bail!("--alpha must lie in [0, 1] and --advantage-quantile in [0, 1)");
    }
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
    let threads = super::bench::threads(flags.threads)?;
    Ok(RsiOptions {
        out: out.to_path_buf(),
        arm: sim_twin::ArmKind::from_name(&flags.arm).context("--arm")?,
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
        alpha: flags.alpha,
        grid: GridSettings {
            cells: flags.grid_cells.max(1),
            min_observations: flags.grid_min_observations,
            min_failures: flags.grid_min_failures,
            min_confidence: flags.grid_min_confidence,
            ..GridSettings::default()
        },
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
            ..Default::default()
        },
        judge: flags.judge.clone(),
        eval_episodes: flags.eval_episodes,
        max_seconds: flags.max_seconds,
        train: super::learn::training_options(&flags.training, threads, 6)?,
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

fn spinner() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
    );
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    bar
}

fn run_one(scene: &sim_twin::Scene, o: &RsiOptions) -> Result<RsiReport> {
    let bar = spinner();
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

fn write_reports(out: &Path, reports: &[RsiReport], pairs: &[(RsiReport, RsiReport)]) -> Result<String> {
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
