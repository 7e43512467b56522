//! `embodirsi scene check | config | grasps | capture`.

use std::path::{Path, PathBuf};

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
    /// The task and reset-group configuration as the planner compiles it: each subtask's
    /// source, target, relation and the arm that does it, and each reset group's
    /// objects and ranges. Prints a table and writes the JSON to --out; fails naming a
    /// subtask that does not compile (an unknown object, no arm reaching it).
    Config(SceneRecordArgs),
    /// The grasp candidates of each subtask's source object on the scene as placed,
    /// screened as `collect` screens them (the pads clear the table, the arm that does
    /// the subtask reaches the pre-grasp, grasp and lift, and clears everything), the
    /// best that pass with their kind, quality and span, the others counted per reason.
    /// Writes the JSON to --out; exits non-zero when a subtask has no grasp.
    Grasps(SceneRecordArgs),
    /// Each camera's view of the scene (its reset of seed 0) as a PNG in --out, with
    /// cameras.json: each camera's file, size, field of view and mount.
    Capture(SceneCaptureArgs),
}

/// The scene a `scene` subcommand looks at.
#[derive(clap::Args, Debug)]
pub struct SceneSelect {
    /// The scene: s1, s2, s3 or a scene TOML file.
    #[arg(long)]
    pub(crate) scene: String,
    /// A station file of the lab's layout (default: the Cobot Magic layout of --arm).
    #[arg(long, value_name = "FILE", conflicts_with = "arm")]
    pub(crate) station: Option<PathBuf>,
    /// Arm model of the default layout: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// Only this subtask (e.g. S3-2); every subtask of the scene otherwise.
    #[arg(long)]
    pub(crate) task: Option<String>,
}

#[derive(clap::Args, Debug)]
pub struct SceneRecordArgs {
    #[command(flatten)]
    pub(crate) select: SceneSelect,
    /// The JSON file to write (atomically; `grasps` writes it whether or not every
    /// subtask has a grasp).
    #[arg(long, value_name = "FILE")]
    pub(crate) out: PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct SceneCaptureArgs {
    #[command(flatten)]
    pub(crate) select: SceneSelect,
    /// Side of the rendered views, px.
    #[arg(long, default_value_t = 224)]
    pub(crate) image_size: usize,
    /// Folder for the PNGs and cameras.json.
    #[arg(long)]
    pub(crate) out: PathBuf,
}

/// The scene (only `task` of it, if given) and the station.
fn load(select: &SceneSelect) -> Result<(sim_twin::Scene, sim_twin::Station)> {
    let mut scene = sim_twin::Scene::load(&select.scene).context("--scene")?;
    if let Some(task) = &select.task {
        let id = scene.task(task).context("--task")?.id.clone();
        scene.spec.tasks.retain(|t| t.id == id);
    }
    Ok((scene, super::station(select.station.as_deref(), &select.arm)?))
}

/// Writes `json` to `file`, whole or not at all (a validator never reads half).
fn write_json(file: &Path, json: &str) -> Result<()> {
    if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("--out: {}", dir.display()))?;
    }
    record::durable::write_atomic(file, json.as_bytes()).context("--out")?;
    Ok(())
}

fn config(args: &SceneRecordArgs) -> Result<bool> {
    let (scene, station) = load(&args.select)?;
    let settings = control::LoopConfig::default().validate().context("loop configuration")?;
    let config = rsi::scene_setup::config(&scene, &station, &settings)?;
    let mut table = format!("{:<8}{:<7}{:<18}{:<12}{}\n", "task", "arm", "source", "relation", "target");
    for t in &config.tasks {
        let relation = serde_json::to_value(t.relation)?.as_str().unwrap_or_default().to_string();
        let arm = format!("{:?}", t.arm).to_lowercase();
        table += &format!("{:<8}{arm:<7}{:<18}{relation:<12}{}\n", t.task, t.source, t.target);
    }
    for g in &config.reset_groups {
        table += &format!(
            "reset group {}: {} (x {:?} m, y {:?} m, yaw {:?} rad)\n",
            g.name,
            g.members.join(", "),
            g.x,
            g.y,
            g.yaw
        );
    }
    emit(table.trim_end());
    write_json(&args.out, &serde_json::to_string_pretty(&config)?)?;
    Ok(true)
}

fn grasps(args: &SceneRecordArgs) -> Result<bool> {
    let (scene, station) = load(&args.select)?;
    let settings = control::LoopConfig::default().validate().context("loop configuration")?;
    let grasps = rsi::scene_setup::grasps(&scene, &station, &settings)?;
    let mut table = format!("{:<8}{:<18}{:>10}{:>8}  best / rejected\n", "task", "source", "candidates", "passed");
    for t in &grasps.tasks {
        let best =
            t.passed.first().map_or("-".into(), |g| format!("{} q {:.2} span {:.3} m", g.kind, g.quality, g.span_m));
        let rejected: Vec<String> = t.rejected.iter().map(|(k, n)| format!("{k} {n}")).collect();
        table += &format!(
            "{:<8}{:<18}{:>10}{:>8}  {best} / {}\n",
            t.task,
            t.source,
            t.candidates,
            t.passed.len(),
            rejected.join(", ")
        );
    }
    let none = grasps.graspless();
    table += &match none.is_empty() {
        true => "every subtask has a grasp".to_string(),
        false => format!("no grasp for {}", none.join(", ")),
    };
    emit(&table);
    write_json(&args.out, &serde_json::to_string_pretty(&grasps)?)?;
    Ok(none.is_empty())
}

fn capture(args: &SceneCaptureArgs) -> Result<bool> {
    if !(16..=1024).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 16..=1024 px", args.image_size);
    }
    let (scene, station) = load(&args.select)?;
    let capture = rsi::scene_setup::capture(&scene, &station, args.image_size, &args.out)?;
    for c in &capture.cameras {
        emit(&format!(
            "{} ({} x {} px, {}): {}",
            c.camera,
            c.width,
            c.height,
            c.mount,
            args.out.join(&c.file).display()
        ));
    }
    write_json(&args.out.join(rsi::scene_setup::CAPTURE_FILE), &serde_json::to_string_pretty(&capture)?)?;
    Ok(true)
}

#[derive(clap::Args, Debug)]
pub struct SceneCheckArgs {
    #[command(flatten)]
    pub(crate) select: SceneSelect,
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
    match which {
        SceneCmd::Check(args) => check(args),
        SceneCmd::Config(args) => config(args),
        SceneCmd::Grasps(args) => grasps(args),
        SceneCmd::Capture(args) => capture(args),
    }
}

fn check(args: &SceneCheckArgs) -> Result<bool> {
    if !(1..=100).contains(&args.attempts) {
        bail!("--attempts: {} is invalid, expected 1..=100", args.attempts);
    }
    if !(16..=1024).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 16..=1024 px", args.image_size);
    }
    let (scene, station) = load(&args.select)?;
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
