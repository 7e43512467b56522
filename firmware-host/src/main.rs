//! `firmware-host`: the robot process of a dual-arm Piper ALOHA station.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

mod bench;
mod commands;

/// The robot process of a dual-arm Piper ALOHA station: the control loop over two CAN
/// buses, and the motor emulator that stands in for the arms.
#[derive(Parser, Debug)]
#[command(name = "firmware-host", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the control loop against the arms (SocketCAN, or the emulated bus): startup
    /// checks, real-time setup, the loop, recording. Prints the session report as JSON.
    Run {
        /// Run config (TOML; see the `config` module docs for every key).
        #[arg(long)]
        config: PathBuf,
    },
    /// Run a campaign: a scene's subtasks x trials (an evaluation) or HIL episodes to a
    /// quota per task, trial by trial in one run of the station: each trial announced
    /// (task, instruction, where each object goes) on stderr and LCM, the policy's prompt
    /// set from its task, its mark recorded, the state and the report written after
    /// every trial. Rerun the same command to resume at the first unfinished trial.
    Campaign(CampaignArgs),
    /// Bring-up check that never enables or moves a drive: opens both buses of a run
    /// config, listens, asks each arm its firmware version, and prints a readiness table
    /// (interface, feedback rates, firmware, joints within limits, status bits, leader
    /// arms, bus errors). Exits non-zero if anything is not ready, naming it.
    Probe(ProbeArgs),
    /// Emulate both arms on the emulated bus, moving like the twin, with the faults of
    /// the config (and run-time fault commands on `<emulated_dir>/emulator.ctl`).
    Emulate {
        /// Emulator config (TOML).
        #[arg(long)]
        config: PathBuf,
    },
    /// Send one run-time fault command to a running emulator (e.g. `bus_off left 200`,
    /// `estop right`, `drop 0.05`, `recover left`, `camera_silent 1`).
    Inject {
        /// The emulated bus directory of the emulator.
        #[arg(long, default_value = "/tmp/embodirsi-can")]
        dir: PathBuf,
        /// The command words.
        #[arg(required = true, num_args = 1..)]
        command: Vec<String>,
    },
    /// Fault soak: the robot process against the emulator for a given time, under a
    /// seeded schedule of faults and disturbances, each session checked (the stop and its
    /// detection time, commands within limits, arms disabled at rest, every committed
    /// episode readable, memory). Writes `soak.json` and `soak.md`; exits non-zero if any
    /// check failed.
    Soak(SoakArgs),
    /// Benchmarks: without a subcommand, the CAN path (command-to-feedback latency over
    /// the emulated bus and the loop rates both arms sustain, against the 1 Mbit/s bus
    /// budget); `bench cameras`, the camera path.
    Bench(BenchArgs),
}

#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
struct BenchArgs {
    #[command(subcommand)]
    what: Option<BenchKind>,
    #[command(flatten)]
    can: CanBenchArgs,
}

#[derive(clap::Args, Debug)]
struct CampaignArgs {
    /// The campaign file (TOML: kind, run_config, scene, subtasks, trials, order, seed,
    /// policy; see `docs/robot.md`).
    #[arg(long, value_name = "FILE")]
    plan: PathBuf,
    /// The campaign folder: `campaign.json` (the state), `report.json` / `report.md`, and
    /// one `sessions/NNN` folder per run (dataset, MCAP log, run report). An existing one
    /// of the same plan is resumed.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct ProbeArgs {
    /// The run config of the station (`firmware-host run`'s): its buses, the driver's
    /// staleness budgets, the joint limits and whether leader arms are fitted.
    #[arg(long)]
    config: PathBuf,
    /// How long to listen, s.
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
    /// Keep every frame heard (and the firmware queries sent) as a candump log, to
    /// replay in tests.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Also write the report as JSON.
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct SoakArgs {
    /// Total time, minutes.
    #[arg(long, default_value_t = 30.0)]
    minutes: f64,
    /// Length of one session's loop, s (each session ends in a stopping fault).
    #[arg(long, default_value_t = 60.0)]
    session_s: f64,
    /// Seed of the schedule (the same seed, the same faults at the same times).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder: one folder per session (configs, logs, MCAP, dataset), soak.json
    /// and soak.md.
    #[arg(long)]
    out: PathBuf,
    /// The driver's feedback staleness deadline, ms (the hardware default is 25; a
    /// machine shared with other load may need more).
    #[arg(long, default_value_t = 25.0)]
    stale_after_ms: f64,
    /// The policy process (default: `embodirsi-policy` beside this executable).
    #[arg(long)]
    policy_exe: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
enum BenchKind {
    /// The camera path with the recorder and the policy bridge on: capture-to-request
    /// latency, dropped frames and CPU per camera, against a baseline without cameras.
    Cameras(bench::cameras::CameraBenchArgs),
    /// What the live view costs the loop: its period error p50 / p99 / max without the
    /// live view, with it, with a Foxglove client that reads and with one that stalls,
    /// in one run against the emulator.
    Live(LiveBenchArgs),
}

#[derive(clap::Args, Debug)]
struct LiveBenchArgs {
    /// Loop rate, Hz.
    #[arg(long, default_value_t = 500.0)]
    rate: f64,
    /// Seconds per run (four runs).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
}

#[derive(clap::Args, Debug)]
struct CanBenchArgs {
    /// Round trips for the latency figure.
    #[arg(long, default_value_t = 5000)]
    round_trips: usize,
    /// Seconds per loop rate.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// Loop rates to try, Hz.
    #[arg(long, value_delimiter = ',', default_value = "250,500,1000,1500,2000")]
    rates: Vec<f64>,
}

fn stop_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).context("installing the signal handler")?;
    }
    Ok(stop)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Run { config } => commands::run(config),
        Command::Campaign(args) => commands::campaign(&args.plan, &args.out),
        Command::Probe(args) => {
            commands::probe(&args.config, args.seconds, args.record.as_deref(), args.report.as_deref())
        }
        Command::Emulate { config } => commands::emulate(config),
        Command::Inject { dir, command } => commands::inject(dir, &command.join(" ")),
        Command::Soak(args) => soak(args),
        Command::Bench(BenchArgs { what: Some(BenchKind::Cameras(args)), .. }) => bench::cameras::run(args),
        Command::Bench(BenchArgs { what: Some(BenchKind::Live(args)), .. }) => {
            if !(args.seconds > 0.0 && args.seconds <= 600.0 && args.rate >= 10.0 && args.rate <= 10_000.0) {
                Err(anyhow::anyhow!("--seconds must be in (0, 600] and --rate within 10..=10000 Hz"))
            } else {
                bench::live::run(args.rate, args.seconds)
            }
        }
        Command::Bench(BenchArgs { can: args, .. }) => {
            if !(args.seconds > 0.0 && args.seconds <= 600.0) || args.round_trips == 0 {
                Err(anyhow::anyhow!("--seconds must be in (0, 600] and --round-trips > 0"))
            } else if args.rates.iter().any(|r| !(*r >= 10.0 && *r <= 10_000.0)) {
                Err(anyhow::anyhow!("--rates must be within 10..=10000 Hz"))
            } else {
                bench::can::run(args.round_trips, args.seconds, &args.rates)
            }
        }
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn soak(args: &SoakArgs) -> Result<bool> {
    let me = std::env::current_exe().context("finding this executable")?;
    let beside = me.with_file_name("embodirsi-policy");
    let options = firmware_host::soak::SoakOptions {
        seconds: args.minutes * 60.0,
        session_s: args.session_s,
        seed: args.seed,
        out: args.out.clone(),
        stale_after_ms: args.stale_after_ms,
        firmware_host: me,
        policy: args.policy_exe.clone().unwrap_or(beside),
    };
    let report = firmware_host::soak::run(&options)?;
    emit(&report.markdown());
    Ok(report.sessions_failed == 0)
}

/// Prints one line to stdout; a closed pipe ends output quietly.
fn emit(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stdout().lock(), "{line}");
}
