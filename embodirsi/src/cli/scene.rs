//! `embodirsi scene check`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;

use super::emit;

#[derive(Subcommand, Debug)]
pub enum SceneCmd {
    /// Checks a scene file a lab wrote, without reading code: it compiles, each subtask
    /// makes demonstrations from a few of the scene's resets (through `collect`'s
    /// validators: reach and grasp, the carried object's sweep, limits and clearance, the
    /// twin's run and its success check), and each camera's view is written as a PNG.
    /// Prints one row per subtask with why it fails, then one JSON line; exits non-zero
    /// when a subtask makes none.
    Check(SceneCheckArgs),
}

#[derive(clap::Args, Debug)]
pub struct SceneCheckArgs {
    /// The scene: s1, s2, s3 or a scene TOML file.
    #[arg(long)]
    pub(crate) scene: String,
    /// A station file of the lab's layout (default: the Cobot Magic layout of the Piper).
    #[arg(long, value_name = "FILE")]
    pub(crate) station: Option<PathBuf>,
    /// Only this subtask (e.g. S3-2); every subtask of the scene otherwise.
    #[arg(long)]
    pub(crate) task: Option<String>,
    /// Attempts per subtask, each from its own reset.
    #[arg(long, default_value_t = 3)]
    pub(crate) attempts: usize,
    /// Seed of the resets (attempt k gets the reset `collect --seed` gives attempt k).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Folder for each camera's view of the scene (PNG).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Side of the rendered views, px.
    #[arg(long, default_value_t = 224)]
    pub(crate) image_size: usize,
    /// Also write the JSON line's report to this file (the supervisor's `scene` skill
    /// validates it), whether or not every subtask passed.
    #[arg(long, value_name = "FILE")]
    pub(crate) report: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
}

pub fn scene(which: &SceneCmd) -> Result<bool> {
    let SceneCmd::Check(args) = which;
    if !(1..=100).contains(&args.attempts) {
        bail!("--attempts: {} is invalid, expected 1..=100", args.attempts);
    }
    if !(16..=1024).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 16..=1024 px", args.image_size);
    }
    let mut scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    if let Some(task) = &args.task {
        let id = scene.task(task).context("--task")?.id.clone();
        scene.spec.tasks.retain(|t| t.id == id);
    }
    let station = match &args.station {
        Some(file) => sim_twin::Station::load(file).context("--station")?,
        None => sim_twin::Station::new(sim_twin::ArmKind::Piper)?,
    };
    let options = rsi::scene_check::CheckOptions {
        attempts: args.attempts,
        seed: args.seed,
        image_size: args.image_size,
        out: args.out.clone(),
        threads: super::threads(args.threads)?,
    };
    let attempts = (scene.spec.tasks.len() * args.attempts) as u64;
    let bar = batch::progress::bar(attempts, "checking", "attempts");
    let report = rsi::scene_check::check_with(scene, station, &options, &|| bar.inc(1))?;
    bar.finish_and_clear();
    emit(report.table().trim_end());
    let json = serde_json::to_string(&report)?;
    emit(&json);
    if let Some(file) = &args.report {
        if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("--report: {}", dir.display()))?;
        }
        // Written whole or not at all: a validator never reads half a report.
        record::durable::write_atomic(file, json.as_bytes()).context("--report")?;
    }
    Ok(report.ok())
}
