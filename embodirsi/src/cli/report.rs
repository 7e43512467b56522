//! `embodirsi report merge-shards`.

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
    let ReportCmd::MergeShards(args) = which;
    let mut reports = Vec::with_capacity(args.reports.len());
    for path in &args.reports {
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
    let merged = record::evaluation::shards::merge(reports)?;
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
