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

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Bench { which: Bench::Loop(args) } => bench_loop(args),
        Command::Kin { which: Kin::Fk(args) } => kin_fk(args),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => {
            eprintln!("error: benchmark targets missed (see the table)");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
