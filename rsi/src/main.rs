//! `embodirsi`: the EmbodiRSI command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use control::LoopConfig;
use control::rt_setup::RtConfig;
use rsi::bench::control_loop::{self, LoopBenchOptions};

/// EmbodiRSI: recursive self-improvement of manipulation policies in a simulation
/// twin, and HIL collection and evaluation on a dual-arm ALOHA.
#[derive(Parser, Debug)]
#[command(name = "embodirsi", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Runs the control loop against the simulation twin in lockstep and prints the
    /// real-time factor (table, then one JSON line).
    Sim(SimArgs),
    /// Renders one camera of a freshly reset scene to a PNG.
    Render(RenderArgs),
    /// LeRobot v3.0 dataset tools.
    Dataset {
        #[command(subcommand)]
        which: DatasetCmd,
    },
    /// Real2Sim tools for reconstruction manifests.
    Real2sim {
        #[command(subcommand)]
        which: Real2Sim,
    },
    /// Kinematics of the shipped arm models.
    Kin {
        #[command(subcommand)]
        which: Kin,
    },
    /// Benchmarks; each prints a table and, as its last stdout line, one JSON object.
    Bench {
        #[command(subcommand)]
        which: Bench,
    },
}

#[derive(Subcommand, Debug)]
enum Kin {
    /// Prints the gripper pose (tool point between the finger pads) and the flange pose
    /// in the arm's base frame as JSON: position in metres, quaternion (w, x, y, z).
    Fk(FkArgs),
}

#[derive(clap::Args, Debug)]
struct FkArgs {
    /// Arm model: piper (AgileX Piper) or vx300s (ViperX 300 6DoF).
    #[arg(long, default_value = "piper")]
    arm: String,
    /// Six joint angles in rad, waist to wrist_rotate, comma separated (e.g. 0,1.2,-1,0,0.3,0).
    #[arg(long, value_delimiter = ',', required = true, allow_negative_numbers = true)]
    joints: Vec<f64>,
    /// Gripper opening, 0 = closed .. 1 = open.
    #[arg(long, default_value_t = 0.0)]
    gripper: f64,
}

#[derive(Subcommand, Debug)]
enum Bench {
    /// The fixed-rate control loop against an in-memory robot, beside a naive
    /// relative-sleep loop doing the same work in the same run.
    Loop(LoopArgs),
    /// Physics steps per second of a scene (2 ms steps, sleeping off), servo-driven
    /// arms against multibody-motor arms in the same run.
    Sim(BenchSimArgs),
    /// Frames per second of the three cameras at 224x224 on one core.
    Render(BenchRenderArgs),
}

#[derive(Subcommand, Debug)]
enum DatasetCmd {
    /// Prints a dataset's description: fps, features, episodes, frames, tasks (JSON).
    Info {
        /// Dataset root (the folder holding meta/ and data/).
        root: PathBuf,
    },
    /// Checks every committed episode: files readable, indices contiguous, timestamps
    /// exactly frame_index / fps. Exits 1 with the offending file named.
    Validate {
        /// Dataset root (the folder holding meta/ and data/).
        root: PathBuf,
    },
    /// Salvages an MCAP log cut short (a killed recorder): every message of every complete
    /// chunk goes into a new, finished file.
    Recover {
        /// The damaged MCAP file.
        #[arg(long)]
        mcap: PathBuf,
        /// Where to write the salvaged log.
        #[arg(long)]
        out: PathBuf,
    },
    /// Merges datasets into a new one, each episode counted once (by its episode id), with
    /// optional filters, as rounds accumulate (paper eq. data_update).
    Merge {
        /// New dataset to write.
        #[arg(long)]
        out: PathBuf,
        /// Keep only successful episodes.
        #[arg(long)]
        successful_only: bool,
        /// At most this many episodes per task.
        #[arg(long)]
        max_per_task: Option<usize>,
        /// Input datasets, in order (the first sets fps and cameras).
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
enum Real2Sim {
    /// Removes interpenetration from a manifest: Parallel Horizontal Rectification between
    /// support groups, then Adaptive Intra-group Rectification (vertical and horizontal).
    Rectify(RectifyArgs),
    /// Rectifies a manifest and writes it as a twin scene (TOML, mesh objects), ready for
    /// `embodirsi sim --scene` and `embodirsi render --scene`.
    Scene(ManifestSceneArgs),
}

#[derive(clap::Args, Debug)]
struct ManifestSceneArgs {
    /// Reconstruction manifest (JSON; meshes relative to it).
    #[arg(long)]
    manifest: PathBuf,
    /// Scene file to write (TOML).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct RectifyArgs {
    /// Reconstruction manifest (JSON; meshes relative to it).
    #[arg(long)]
    manifest: PathBuf,
    /// Where to write the rectified manifest (JSON); not written when absent.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct RenderArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    scene: String,
    /// Seed of the reset draw.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Camera: cam_high, cam_left_wrist or cam_right_wrist.
    #[arg(long, default_value = "cam_high")]
    camera: String,
    /// Output PNG file.
    #[arg(long)]
    out: PathBuf,
    /// Image width, px.
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Image height, px.
    #[arg(long, default_value_t = 480)]
    height: usize,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    arm: String,
}

#[derive(clap::Args, Debug)]
struct BenchRenderArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    scene: String,
    /// Frames (each: all three cameras) to render.
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// Image side, px.
    #[arg(long, default_value_t = 224)]
    size: usize,
}

#[derive(clap::Args, Debug)]
struct SimArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    scene: String,
    /// Seed of the reset draw.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Simulated seconds to run.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    arm: String,
    /// What the arms do: hold the home pose, or sway under a scripted chunk policy.
    #[arg(long, value_enum, default_value = "sway")]
    motion: rsi::twin_run::Motion,
    /// Record the run (50 Hz, three cameras) as a LeRobot v3.0 dataset in this new folder.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Side of the recorded camera images, px.
    #[arg(long, default_value_t = 224)]
    image_size: usize,
    /// Also log the run to this MCAP file for Foxglove (joint states, events, object
    /// poses, cam_high at 10 Hz).
    #[arg(long)]
    mcap: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct BenchSimArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    scene: String,
    /// Simulated seconds per drive.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    arm: String,
    /// Seed of the reset draw.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(clap::Args, Debug)]
struct LoopArgs {
    /// Control rate in Hz (overrides the config file's rate_hz).
    #[arg(long)]
    rate: Option<f64>,
    /// Seconds each of the two loops runs.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Busy-wait before each deadline, in microseconds: the loop sleeps until this long
    /// before the deadline, then spins, which absorbs the kernel timer's wake-up jitter
    /// (tens of us on a VM) at the cost of that share of one core.
    #[arg(long, default_value_t = 300.0)]
    spin_us: f64,
    /// Loop configuration (TOML; see `control::LoopConfig`). Defaults apply without it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Lock the process's memory (mlockall) for the real-time loop.
    #[arg(long)]
    lock_memory: bool,
    /// SCHED_FIFO priority (1-99) for the real-time loop thread.
    #[arg(long)]
    fifo_priority: Option<i32>,
    /// Pin the real-time loop thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Exit with status 1 when the targets (p99 <= 10 us, >= 20x better than baseline) are missed.
    #[arg(long)]
    check: bool,
}

fn load_config(path: Option<&PathBuf>) -> Result<LoopConfig> {
    let Some(path) = path else {
        return Ok(LoopConfig::default());
    };
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    LoopConfig::from_toml_str(&text).with_context(|| format!("in {}", path.display()))
}

fn bench_loop(args: &LoopArgs) -> Result<bool> {
    let mut config = load_config(args.config.as_ref())?;
    if let Some(rate) = args.rate {
        config.rate_hz = rate;
    }
    let settings = config.validate().context(if args.rate.is_some() { "--rate" } else { "loop configuration" })?;
    if !args.seconds.is_finite() || args.seconds <= 0.0 || args.seconds > 3600.0 {
        bail!("--seconds: {} is invalid, expected a duration in (0, 3600] s", args.seconds);
    }
    if !args.spin_us.is_finite() || args.spin_us < 0.0 || args.spin_us * 1e3 > settings.period_ns as f64 {
        bail!("--spin-us: {} is invalid, expected 0 ..= one period ({} us)", args.spin_us, settings.period_ns / 1000);
    }
    let options = LoopBenchOptions {
        settings,
        seconds: args.seconds,
        spin_ns: (args.spin_us * 1e3) as u64,
        rt: RtConfig { lock_memory: args.lock_memory, fifo_priority: args.fifo_priority, cpu: args.cpu },
    };
    eprintln!("running the real-time loop, then the baseline, {:.1} s each ...", args.seconds);
    let report = control_loop::run(&options)?;
    emit(control_loop::table(&report).trim_end());
    emit(&serde_json::to_string(&report)?);
    let met = report.realtime.p99_period_error_us <= 10.0 && report.p99_period_error_ratio >= 20.0;
    if !met && args.check {
        eprintln!("error: benchmark targets missed (see the table)");
    }
    Ok(met || !args.check)
}

/// Writes one line to stdout; a closed pipe (`| head`) ends the output quietly instead of panicking.
fn emit(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
}

fn kin_fk(args: &FkArgs) -> Result<bool> {
    let model = sim_twin::ArmKind::from_name(&args.arm)?.load()?;
    let q: [f64; 6] =
        args.joints.as_slice().try_into().map_err(|_| {
            anyhow::anyhow!("--joints: expected 6 angles (waist..wrist_rotate), got {}", args.joints.len())
        })?;
    for (i, (angle, joint)) in q.iter().zip(&model.joints).enumerate() {
        if !angle.is_finite() {
            bail!("--joints: angle {} ({}) is not a number", i + 1, joint.name);
        }
        if *angle < joint.lower || *angle > joint.upper {
            eprintln!("warning: {} = {angle} rad is outside its limits [{}, {}]", joint.name, joint.lower, joint.upper);
        }
    }
    if !(0.0..=1.0).contains(&args.gripper) {
        bail!("--gripper: {} is invalid, expected an opening in [0, 1]", args.gripper);
    }
    let pose = model.forward_kinematics(&q, args.gripper);
    let frame = |p: &nalgebra::Isometry3<f64>| {
        let t = p.translation.vector;
        let r = p.rotation;
        serde_json::json!({"position_m": [t.x, t.y, t.z], "quaternion_wxyz": [r.w, r.i, r.j, r.k]})
    };
    let out = serde_json::json!({
        "arm": args.arm,
        "frame": "base",
        "joints_rad": q,
        "gripper": args.gripper,
        "tcp": frame(&pose.tcp),
        "flange": frame(&pose.links[6]),
    });
    emit(&serde_json::to_string(&out)?);
    Ok(true)
}

fn check_seconds(flag: &str, seconds: f64) -> Result<()> {
    if !seconds.is_finite() || seconds <= 0.0 || seconds > 3600.0 {
        bail!("{flag}: {seconds} is invalid, expected a duration in (0, 3600] s");
    }
    Ok(())
}

fn sim(args: &SimArgs) -> Result<bool> {
    check_seconds("--seconds", args.seconds)?;
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let arm = sim_twin::ArmKind::from_name(&args.arm).context("--arm")?;
    if !(1..=4096).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 1..=4096 px", args.image_size);
    }
    let record = args
        .record
        .as_ref()
        .map(|root| rsi::twin_run::RecordOptions { root: root.clone(), image_size: args.image_size });
    let mcap = args.mcap.as_ref().map(|path| rsi::twin_run::McapOptions { path: path.clone() });
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).context("installing the signal handler")?;
    }
    let run = rsi::twin_run::SimRun {
        arm,
        seed: args.seed,
        seconds: args.seconds,
        motion: args.motion,
        record: record.as_ref(),
        mcap: mcap.as_ref(),
    };
    let r = rsi::twin_run::run(scene, &run, &stop)?;
    emit(&format!(
        "scene {} seed {}: {:.2} s simulated in {:.2} s wall, real-time factor {:.1}\n\
         {} ticks at 500 Hz, {} limited, {} objects moved, state hash {:016x}",
        r.scene,
        r.seed,
        r.sim_seconds,
        r.wall_seconds,
        r.real_time_factor,
        r.ticks,
        r.limited_ticks,
        r.objects_moved,
        r.state_hash
    ));
    emit(&serde_json::to_string(&r)?);
    if r.interrupted {
        eprintln!(
            "interrupted after {:.2} s: logs finished cleanly, the unfinished episode not recorded",
            r.sim_seconds
        );
    }
    Ok(!r.interrupted)
}

fn bench_sim(args: &BenchSimArgs) -> Result<bool> {
    check_seconds("--seconds", args.seconds)?;
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let arm = sim_twin::ArmKind::from_name(&args.arm).context("--arm")?;
    eprintln!("simulating {:.1} s per drive ...", args.seconds);
    let r = rsi::bench::sim::run(&scene, arm, args.seed, args.seconds)?;
    emit(rsi::bench::sim::table(&r).trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

fn render(args: &RenderArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let arm = sim_twin::ArmKind::from_name(&args.arm).context("--arm")?;
    let name = sim_twin::render::CameraName::from_name(&args.camera).context("--camera")?;
    let twin = sim_twin::Twin::new(scene, sim_twin::Station::new(arm)?, args.seed)?;
    let rig = sim_twin::render::Camera::default_rig(args.width, args.height);
    let camera = rig.iter().find(|c| c.name == name).ok_or_else(|| anyhow::anyhow!("--camera: not in the rig"))?;
    let renderer = sim_twin::render::Renderer::new(&twin);
    let mut frame = sim_twin::render::Frame::new(args.width, args.height);
    renderer.render(&twin, camera, &mut frame).context("--width / --height")?;
    frame.write_png(&args.out)?;
    emit(&serde_json::to_string(&serde_json::json!({
        "scene": twin.scene().spec.name, "seed": args.seed, "camera": args.camera,
        "width": args.width, "height": args.height, "out": args.out,
    }))?);
    Ok(true)
}

fn bench_render(args: &BenchRenderArgs) -> Result<bool> {
    if args.frames == 0 || args.size == 0 || args.size > 4096 {
        bail!("--frames must be > 0 and --size within 1..=4096");
    }
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let r = rsi::bench::render::run(scene, args.frames, args.size)?;
    emit(rsi::bench::render::table(&r).trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

fn real2sim_rectify(args: &RectifyArgs) -> Result<bool> {
    let loaded = sim_twin::real2sim::LoadedManifest::load(&args.manifest)?;
    let (rectified, report) = sim_twin::real2sim::rectify(&loaded)?;
    let mut table = format!(
        "{}: {} objects in {} support groups, root `{}`, {} parallel batches\n\
         overlapping pairs: {} before, {} after\n\n{:<12}{:>12}{:>22}{:>28}\n",
        rectified.name,
        report.objects.len(),
        report.groups.len(),
        report.root,
        report.batches.len(),
        report.overlaps_before.len(),
        report.overlaps_after.len(),
        "object",
        "table dz (m)",
        "PHR dx, dy (m)",
        "AIR dx, dy, dz (m)"
    );
    for o in &report.objects {
        table += &format!(
            "{:<12}{:>12.4}{:>11.4}{:>11.4}{:>10.4}{:>9.4}{:>9.4}\n",
            o.name, o.table_dz, o.phr[0], o.phr[1], o.air[0], o.air[1], o.air[2]
        );
    }
    emit(table.trim_end());
    if let Some(out) = &args.out {
        std::fs::write(out, serde_json::to_string_pretty(&rectified)?)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    emit(&serde_json::to_string(&report)?);
    Ok(report.overlaps_after.is_empty())
}

fn real2sim_scene(args: &ManifestSceneArgs) -> Result<bool> {
    let loaded = sim_twin::real2sim::LoadedManifest::load(&args.manifest)?;
    let (rectified, report) = sim_twin::real2sim::rectify(&loaded)?;
    if !report.overlaps_after.is_empty() {
        bail!("{}: overlaps remain after rectification: {:?}", args.manifest.display(), report.overlaps_after);
    }
    let dir = args.manifest.parent().unwrap_or(std::path::Path::new("."));
    let spec = sim_twin::real2sim::to_scene(&rectified, dir);
    let text = toml::to_string(&spec).context("encoding the scene")?;
    std::fs::write(&args.out, &text).with_context(|| format!("writing {}", args.out.display()))?;
    // Load it back the way `--scene` will: a scene we cannot load is not written silently.
    let scene = sim_twin::Scene::load(&args.out.display().to_string())?;
    emit(&serde_json::to_string(&serde_json::json!({
        "scene": scene.spec.name, "objects": scene.spec.objects.len(), "out": args.out,
        "overlaps_before": report.overlaps_before.len(), "overlaps_after": 0,
    }))?);
    Ok(true)
}

fn dataset(which: &DatasetCmd) -> Result<bool> {
    match which {
        DatasetCmd::Info { root } => {
            let ds = record::lerobot::Dataset::open(root)?;
            let tasks: std::collections::BTreeSet<&String> = ds.episodes.iter().flat_map(|e| &e.tasks).collect();
            emit(&serde_json::to_string(&serde_json::json!({
                "root": root, "codebase_version": ds.info.codebase_version, "fps": ds.info.fps,
                "robot_type": ds.info.robot_type, "episodes": ds.info.total_episodes, "frames": ds.info.total_frames,
                "tasks": tasks, "features": ds.info.features.keys().collect::<Vec<_>>(),
            }))?);
            Ok(true)
        }
        DatasetCmd::Merge { out, successful_only, max_per_task, inputs } => {
            let filter =
                record::lerobot::MergeFilter { successful_only: *successful_only, max_per_task: *max_per_task };
            let report = record::lerobot::merge(inputs, out, &filter)?;
            emit(&format!(
                "{}: {} episodes written of {} read ({} duplicates, {} filtered)",
                out.display(),
                report.episodes_written,
                report.episodes_read,
                report.duplicates,
                report.filtered
            ));
            emit(&serde_json::to_string(&report)?);
            Ok(true)
        }
        DatasetCmd::Recover { mcap, out } => {
            let r = record::mcap_log::recover(mcap, out)?;
            emit(&format!(
                "{}: {} messages salvaged into {}{}",
                mcap.display(),
                r.messages,
                out.display(),
                if r.input_complete { " (the input was complete)" } else { "" }
            ));
            emit(&serde_json::to_string(&r)?);
            Ok(true)
        }
        DatasetCmd::Validate { root } => {
            let ds = record::lerobot::Dataset::open(root)?;
            let frames = ds.validate()?;
            emit(&format!(
                "{}: valid LeRobot v3.0 dataset, {} episodes, {frames} frames at {} fps",
                root.display(),
                ds.info.total_episodes,
                ds.info.fps
            ));
            Ok(true)
        }
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Bench { which: Bench::Loop(args) } => bench_loop(args),
        Command::Bench { which: Bench::Sim(args) } => bench_sim(args),
        Command::Sim(args) => sim(args),
        Command::Render(args) => render(args),
        Command::Dataset { which } => dataset(which),
        Command::Real2sim { which: Real2Sim::Rectify(args) } => real2sim_rectify(args),
        Command::Real2sim { which: Real2Sim::Scene(args) } => real2sim_scene(args),
        Command::Bench { which: Bench::Render(args) } => bench_render(args),
        Command::Kin { which: Kin::Fk(args) } => kin_fk(args),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        // The command said why itself.
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
