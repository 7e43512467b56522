//! `embodirsi report merge | merge-shards | rounds`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;

use super::emit;

#[derive(Subcommand, Debug)]
pub enum ReportCmd {
    /// Joins the reports of a sharded evaluation (`eval --num-shards N`, one per shard)
    /// into the report the whole evaluation on one machine gives, byte for byte; refuses
    /// shards of different evaluations, a missing shard, one given twice or cut short.
    /// Writes report.json, report.md and resets.png into --out.
    MergeShards(MergeShardsArgs),
    /// Pools whole evaluations (campaigns on the robot over days or robots, `eval` runs)
    /// into one table: every trial of every report, in the order given, each task's
    /// trials numbered again; refuses reports of different policies, settings or scenes
    /// unless --allow-mixed, a shard's report, and a report given twice. Writes
    /// report.json, report.md and resets.png into --out.
    Merge(MergeArgs),
    /// Every round's evaluation of an RSI run side by side, R0 first, and with --static
    /// the static baseline's rounds against the loop's at matched budgets: the tables
    /// and plot `embodirsi rsi` writes (report.md, report.json, report.png into --out).
    /// The supervisor's `compare` skill runs it on its workflow's evaluations. Refuses
    /// reports of other scenes or subtasks than R0's, and budgets that do not match the
    /// rounds.
    Rounds(RoundsArgs),
}

#[derive(clap::Args, Debug)]
pub struct RoundsArgs {
    /// The RSI loop's evaluation reports of R0, R1, ..., in order (report.json files or
    /// the folders holding them).
    #[arg(required = true)]
    pub(crate) reports: Vec<PathBuf>,
    /// The static baseline's reports of R1, R2, ... (it shares R0), one per round after
    /// R0; give it once per report.
    #[arg(long = "static")]
    pub(crate) static_reports: Vec<PathBuf>,
    /// Cumulative demonstrations per subtask of each round, R0 first, comma-separated
    /// (the tables' budgets: the static baseline's round K has the loop's).
    #[arg(long, value_delimiter = ',', required = true)]
    pub(crate) budgets: Vec<usize>,
    /// Folder for report.md, report.json and report.png.
    #[arg(long)]
    pub(crate) out: PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// The reports' report.json files (or the folders holding them: a campaign's
    /// folder, an `eval --out`).
    #[arg(required = true)]
    pub(crate) reports: Vec<PathBuf>,
    /// Folder for the pooled report.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Pool reports of different policies, settings or scenes (the report names each).
    #[arg(long)]
    pub(crate) allow_mixed: bool,
    /// The scene (s1, s2, s3 or a scene TOML file), for the resets plot (default: the
    /// scene the trials name, if it is a shipped one; without one, no plot).
    #[arg(long)]
    pub(crate) scene: Option<String>,
}

#[derive(clap::Args, Debug)]
pub struct MergeShardsArgs {
    /// The shards' report.json files (or the folders holding them), any order.
    #[arg(required = true)]
    pub(crate) reports: Vec<PathBuf>,
    /// Folder for the merged report.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// The scene (s1, s2, s3 or a scene TOML file), for the resets plot (default: the
    /// scene the trials name, if it is a shipped one).
    #[arg(long)]
    pub(crate) scene: Option<String>,
}

/// Largest report read, bytes (a 50-episode x 14-subtask report is about 1 MB).
const MAX_REPORT_BYTES: u64 = 256 << 20;

pub fn report(which: &ReportCmd) -> Result<bool> {
    match which {
        ReportCmd::MergeShards(args) => merge_shards(args),
        ReportCmd::Merge(args) => merge(args),
        ReportCmd::Rounds(args) => rounds(args),
    }
}

/// Reads every report of `paths` (files, or folders holding a report.json).
pub(crate) fn read_reports(paths: &[PathBuf]) -> Result<Vec<record::evaluation::EvaluationReport>> {
    let mut reports = Vec::with_capacity(paths.len());
    for path in paths {
        let file = if path.is_dir() { path.join("report.json") } else { path.clone() };
        let size = std::fs::metadata(&file).with_context(|| format!("{}", file.display()))?.len();
        if size > MAX_REPORT_BYTES {
            bail!("{}: {size} bytes, more than an evaluation report's {MAX_REPORT_BYTES}", file.display());
        }
        let text = std::fs::read_to_string(&file).with_context(|| format!("{}", file.display()))?;
        let r: record::evaluation::EvaluationReport =
            serde_json::from_str(&text).with_context(|| format!("{}: not an evaluation report", file.display()))?;
        reports.push(r);
    }
    Ok(reports)
}

fn merge(args: &MergeArgs) -> Result<bool> {
    let pooled = record::evaluation::pool::pool(read_reports(&args.reports)?, args.allow_mixed)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    std::fs::write(args.out.join("report.json"), serde_json::to_string_pretty(&pooled)?)?;
    let named = args.scene.clone().or_else(|| pooled.trials.first().map(|t| t.scene.clone()));
    match named.as_deref().map(|s| (s, sim_twin::Scene::load(s))) {
        Some((_, Ok(scene))) => rsi::eval::write_views(&pooled, &scene, &args.out)?,
        Some((name, Err(_))) if args.scene.is_some() => bail!("--scene {name:?}: not a scene"),
        // Reports of the robot name no scene of the twin: the table without the plot.
        _ => std::fs::write(args.out.join("report.md"), record::evaluation::markdown(&pooled))?,
    }
    emit(&record::evaluation::table(&pooled));
    Ok(true)
}

fn merge_shards(args: &MergeShardsArgs) -> Result<bool> {
    let merged = record::evaluation::shards::merge(read_reports(&args.reports)?)?;
    let scene_name = match &args.scene {
        Some(s) => s.clone(),
        None => merged.trials.first().map(|t| t.scene.clone()).unwrap_or_default(),
    };
    let scene = sim_twin::Scene::load(&scene_name)
        .with_context(|| format!("the scene {scene_name:?} for the resets plot (pass --scene FILE)"))?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    std::fs::write(args.out.join("report.json"), serde_json::to_string_pretty(&merged)?)?;
    rsi::eval::write_views(&merged, &scene, &args.out)?;
    emit(&record::evaluation::table(&merged));
    Ok(true)
}

fn rounds(args: &RoundsArgs) -> Result<bool> {
    let adaptive = read_reports(&args.reports)?;
    let baseline = read_reports(&args.static_reports)?;
    let named: Vec<PathBuf> = args.reports.iter().chain(&args.static_reports).cloned().collect();
    let (loop_report, static_report) = round_records(adaptive, baseline, &args.budgets, &named)?;
    let pairs: Vec<_> = static_report.into_iter().map(|s| (s, loop_report.clone())).collect();
    let md = super::rsi::write_reports(&args.out, std::slice::from_ref(&loop_report), &pairs)?;
    emit(&md);
    Ok(true)
}

/// The RSI loop's rounds from its evaluation reports (R0 first) and, when `baseline` has
/// any, the static arm's (R1 on; it shares R0), with `budgets` cumulative demonstrations
/// per subtask of each round. Refuses reports of other scenes or subtasks than R0's
/// (`named` names each report, the loop's first) and budgets that do not match.
pub(crate) fn round_records(
    adaptive: Vec<record::evaluation::EvaluationReport>,
    baseline: Vec<record::evaluation::EvaluationReport>,
    budgets: &[usize],
    named: &[PathBuf],
) -> Result<(rsi::rounds::RsiReport, Option<rsi::rounds::RsiReport>)> {
    use rsi::rounds::{Collection, RoundResult, RsiReport};
    if budgets.len() != adaptive.len() {
        bail!("--budgets: {} budgets for {} rounds (R0 and after)", budgets.len(), adaptive.len());
    }
    if !baseline.is_empty() && baseline.len() + 1 != adaptive.len() {
        bail!("--static: {} reports; the loop has {} rounds after R0", baseline.len(), adaptive.len() - 1);
    }
    let tasks = |r: &record::evaluation::EvaluationReport| r.tasks.iter().map(|t| t.task.clone()).collect::<Vec<_>>();
    let Some(r0) = adaptive.first() else { bail!("no evaluation report of R0") };
    let name = |i: usize| named.get(i).map_or_else(|| format!("report {i}"), |p| p.display().to_string());
    let [scene] = &r0.scenes[..] else {
        bail!("{}: {} scenes; a rounds report is of one scene", name(0), r0.scenes.len());
    };
    for (i, r) in adaptive.iter().chain(&baseline).enumerate() {
        if r.scenes.iter().map(|s| &s.scene).ne([&scene.scene]) || tasks(r) != tasks(r0) {
            bail!("{}: not an evaluation of R0's scene {} and subtasks {:?}", name(i), scene.scene, tasks(r0));
        }
    }
    let (scene, r0) = (scene.scene.clone(), r0.clone());
    // R0 first (shared by both arms), then the arm's rounds.
    let arm = |collection: Collection, reports: Vec<record::evaluation::EvaluationReport>| RsiReport {
        scene: scene.clone(),
        rounds: reports
            .into_iter()
            .enumerate()
            .map(|(round, evaluation)| RoundResult {
                round,
                collection: if round == 0 { Collection::Adaptive } else { collection },
                cumulative_per_task: budgets[round],
                checkpoint: PathBuf::from(&evaluation.policy),
                evaluation,
            })
            .collect(),
    };
    let static_report = match baseline.is_empty() {
        true => None,
        false => Some(arm(Collection::Static, [vec![r0], baseline].concat())),
    };
    Ok((arm(Collection::Adaptive, adaptive), static_report))
}
