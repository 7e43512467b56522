//! `embodirsi bench loop|sim|render|record|bridge`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use control::LoopConfig;
use control::bench::{self as control_loop, LoopBenchOptions};
use control::rt_setup::RtConfig;

use super::learn::BenchLearnArgs;
use super::rsi::BenchRsiArgs;
use super::{check_seconds, emit, threads};

#[derive(Subcommand, Debug)]
pub enum Bench {
    /// The fixed-rate control loop against an in-memory robot, beside a naive
    /// relative-sleep loop doing the same work in the same run.
    Loop(LoopArgs),
    /// Physics steps per second of a scene (2 ms steps, sleeping off), servo-driven
    /// arms against multibody-motor arms in the same run.
    Sim(BenchSimArgs),
    /// Frames per second of the three cameras at 224x224 on one core.
    Render(BenchRenderArgs),
    /// The LeRobot dataset writer fed at 50 Hz x 3 cameras at 480x640 by a synthetic
    /// source: dropped frames, writer CPU share, MB written and MB/s.
    Record(BenchRecordArgs),
    /// Round trip of an observation (3 cameras) to a 50 x 14 chunk with the echo policy,
    /// over iceoryx2 shared memory and the openpi websocket protocol in the same run.
    Bridge(BenchBridgeArgs),
    /// Expert demonstrations without rendering: per subtask attempts, accepted,
    /// acceptance rate, rejections per validator, accepted demos per core-minute.
    Collect(BenchCollectArgs),
    /// The built-in policy per data budget: collects demonstrations, trains a checkpoint
    /// per budget (each from the previous one), evaluates each autonomously; prints
    /// training minutes per epoch and success per subtask. Stages are reused on rerun.
    Learn(BenchLearnArgs),
    /// R0 -> R2 adaptive and static at matched budgets on each scene; prints the
    /// task-level table per round and the paper's static-versus-adaptive comparison.
    Rsi(BenchRsiArgs),
}

#[derive(clap::Args, Debug)]
pub struct BenchBridgeArgs {
    /// Round trips per transport and image size.
    #[arg(long, default_value_t = 2000)]
    pub(crate) round_trips: usize,
}

#[derive(clap::Args, Debug)]
pub struct BenchRenderArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    pub(crate) scene: String,
    /// Frames (each: all three cameras) to render.
    #[arg(long, default_value_t = 300)]
    pub(crate) frames: usize,
    /// Image side, px.
    #[arg(long, default_value_t = 224)]
    pub(crate) size: usize,
}

#[derive(clap::Args, Debug)]
pub struct BenchSimArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    pub(crate) scene: String,
    /// Simulated seconds per drive.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) seconds: f64,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// Seed of the reset draw.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
}

#[derive(clap::Args, Debug)]
pub struct BenchCollectArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    pub(crate) scene: String,
    /// Only this subtask (e.g. S1-2); all of the scene's otherwise.
    #[arg(long)]
    pub(crate) task: Option<String>,
    /// Attempts per subtask, each with its own reset in the scene's base ranges.
    #[arg(long, default_value_t = 20)]
    pub(crate) attempts: usize,
    /// Collection seed (attempt seeds derive from it, the task and the attempt number).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// Exit with status 1 when a target (>= 90 % acceptance per subtask, >= 60 demos per
    /// core-minute) is missed.
    #[arg(long)]
    pub(crate) check: bool,
    /// Stabilization passes of the twin's physics solver per step (0: the twin's
    /// default; 1: rapier's, which brings a standing bottle to rest at some cost).
    #[arg(long, default_value_t = sim_twin::station::DEFAULT_STABILIZATION_ITERATIONS)]
    pub(crate) stabilization_iterations: usize,
}

#[derive(clap::Args, Debug)]
pub struct BenchRecordArgs {
    /// Seconds of recording.
    #[arg(long, default_value_t = 60.0)]
    pub(crate) seconds: f64,
    /// Frames per second.
    #[arg(long, default_value_t = 50)]
    pub(crate) fps: u32,
    /// Image height, px.
    #[arg(long, default_value_t = 480)]
    pub(crate) height: usize,
    /// Image width, px.
    #[arg(long, default_value_t = 640)]
    pub(crate) width: usize,
    /// Seconds per episode; each is committed when it ends.
    #[arg(long, default_value_t = 20.0)]
    pub(crate) episode_seconds: f64,
    /// Keep the dataset in this directory (default: a temporary directory, removed afterwards).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Record MP4 video through ffmpeg instead of PNG images.
    #[arg(long)]
    pub(crate) video: bool,
    /// Exit with status 1 when a target (0 dropped frames, writer < 25 % of a core) is missed.
    #[arg(long)]
    pub(crate) check: bool,
}

#[derive(clap::Args, Debug)]
pub struct LoopArgs {
    /// Control rate in Hz (overrides the config file's rate_hz).
    #[arg(long)]
    pub(crate) rate: Option<f64>,
    /// Seconds each of the two loops runs.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) seconds: f64,
    /// Busy-wait before each deadline, in microseconds: the loop sleeps until this long
    /// before the deadline, then spins, which absorbs the kernel timer's wake-up jitter
    /// (tens of us on a VM) at the cost of that share of one core.
    #[arg(long, default_value_t = 300.0)]
    pub(crate) spin_us: f64,
    /// Loop configuration (TOML; see `control::LoopConfig`). Defaults apply without it.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Lock the process's memory (mlockall) for the real-time loop.
    #[arg(long)]
    pub(crate) lock_memory: bool,
    /// SCHED_FIFO priority (1-99) for the real-time loop thread.
    #[arg(long)]
    pub(crate) fifo_priority: Option<i32>,
    /// Pin the real-time loop thread to this CPU.
    #[arg(long)]
    pub(crate) cpu: Option<usize>,
    /// Exit with status 1 when the targets (p99 <= 10 us, >= 20x better than baseline) are missed.
    #[arg(long)]
    pub(crate) check: bool,
}

pub fn load_config(path: Option<&PathBuf>) -> Result<LoopConfig> {
    let Some(path) = path else {
        return Ok(LoopConfig::default());
    };
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    LoopConfig::from_toml_str(&text).with_context(|| format!("in {}", path.display()))
}

pub fn bench_loop(args: &LoopArgs) -> Result<bool> {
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
    let report = control_loop::run(&options).map_err(|e| anyhow::anyhow!(e))?;
    emit(control_loop::table(&report).trim_end());
    emit(&serde_json::to_string(&report)?);
    let met = report.realtime.p99_period_error_us <= 10.0 && report.p99_period_error_ratio >= 20.0;
    if !met && args.check {
        eprintln!("error: benchmark targets missed (see the table)");
    }
    Ok(met || !args.check)
}

pub fn bench_sim(args: &BenchSimArgs) -> Result<bool> {
    check_seconds("--seconds", args.seconds)?;
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let arm = sim_twin::ArmKind::from_name(&args.arm).context("--arm")?;
    eprintln!("simulating {:.1} s per drive ...", args.seconds);
    let r = sim_twin::bench::physics::run(&scene, arm, args.seed, args.seconds).map_err(|e| anyhow::anyhow!(e))?;
    emit(sim_twin::bench::physics::table(&r).trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

pub fn bench_render(args: &BenchRenderArgs) -> Result<bool> {
    if args.frames == 0 || args.size == 0 || args.size > 4096 {
        bail!("--frames must be > 0 and --size within 1..=4096");
    }
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let r = sim_twin::bench::render::run(scene, args.frames, args.size).map_err(|e| anyhow::anyhow!(e))?;
    emit(sim_twin::bench::render::table(&r).trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

pub fn bench_record(args: &BenchRecordArgs) -> Result<bool> {
    check_seconds("--seconds", args.seconds)?;
    check_seconds("--episode-seconds", args.episode_seconds)?;
    if args.fps == 0 || args.fps > 1000 {
        bail!("--fps: {} is invalid, expected 1..=1000", args.fps);
    }
    if args.height == 0 || args.width == 0 || args.height > 4096 || args.width > 4096 {
        bail!("--height and --width must be within 1..=4096 px");
    }
    let (out, temporary) = match &args.out {
        Some(dir) => (dir.clone(), false),
        None => (std::env::temp_dir().join(format!("embodirsi-bench-record-{}", std::process::id())), true),
    };
    let options = record::bench::RecordBenchOptions {
        seconds: args.seconds,
        fps: args.fps,
        height: args.height,
        width: args.width,
        episode_seconds: args.episode_seconds,
        out: out.clone(),
        video: args.video,
    };
    eprintln!("recording {:.1} s of synthetic frames into {} ...", args.seconds, out.display());
    let report = record::bench::run(&options);
    if temporary {
        let _ = std::fs::remove_dir_all(&out);
    }
    let report = report.map_err(|e| anyhow::anyhow!(e))?;
    emit(record::bench::table(&report).trim_end());
    emit(&serde_json::to_string(&report)?);
    let met = report.frames_dropped == 0 && report.writer_cpu_share < 0.25;
    if !met && args.check {
        eprintln!("error: benchmark targets missed (see the table)");
    }
    Ok(met || !args.check)
}

pub fn bench_bridge(args: &BenchBridgeArgs) -> Result<bool> {
    if args.round_trips < 10 {
        bail!("--round-trips must be >= 10");
    }
    eprintln!("timing {} round trips per transport and image size ...", args.round_trips);
    let r = policy_bridge::bench::run(args.round_trips).map_err(|e| anyhow::anyhow!(e))?;
    emit(policy_bridge::bench::table(&r).trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

pub fn bench_collect(args: &BenchCollectArgs) -> Result<bool> {
    if args.attempts == 0 {
        bail!("--attempts: 0 is invalid, expected at least 1");
    }
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let arm = sim_twin::ArmKind::from_name(&args.arm).context("--arm")?;
    let threads = threads(args.threads)?;
    eprintln!("generating {} attempts per subtask on {threads} threads ...", args.attempts);
    let mut station = sim_twin::Station::new(arm)?;
    station.stabilization_iterations = args.stabilization_iterations;
    let r = rsi::bench::collect::run(scene, station, args.seed, args.attempts, args.task.as_deref(), threads)?;
    emit(rsi::bench::collect::table(&r).trim_end());
    emit(&serde_json::to_string(&r)?);
    let met = r.min_acceptance >= 0.9 && r.demos_per_core_minute >= 60.0;
    if !met && args.check {
        eprintln!("error: benchmark targets missed (see the table)");
    }
    Ok(met || !args.check)
}
