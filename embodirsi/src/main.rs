//! `embodirsi`: the EmbodiRSI command line.

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use cli::bench::Bench;
use cli::collect::CollectArgs;
use cli::dataset::DatasetCmd;
use cli::eval::EvalArgs;
use cli::kin::Kin;
use cli::learn::{AnnotateArgs, ServePolicyArgs, TrainArgs};
use cli::real2sim::Real2Sim;
use cli::rsi::RsiArgs;
use cli::sim::{RenderArgs, SimArgs};

mod cli;

/// EmbodiRSI: recursive self-improvement of manipulation policies in a simulation
/// twin, and HIL collection and evaluation on a dual-arm ALOHA.
#[derive(Parser, Debug)]
#[command(name = "embodirsi", version)]
pub struct Cli {
    /// Threads one network pass may use (candle's matrix products and the im2col
    /// unfolding; every subcommand, and the processes it starts). Default 1, or
    /// RAYON_NUM_THREADS when set: small batches split poorly, and evaluation,
    /// annotation and collection already run their episodes on parallel workers. The
    /// weights do not depend on it.
    #[arg(long, global = true)]
    compute_threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Runs the control loop against the simulation twin in lockstep and prints the
    /// real-time factor (table, then one JSON line).
    Sim(SimArgs),
    /// Generates validated expert demonstrations in the twin (50 Hz, through the control
    /// loop) and writes the accepted ones as a LeRobot v3.0 dataset, with every attempt
    /// logged to attempts.jsonl.
    Collect(CollectArgs),
    /// Trains the built-in policy (keypoint CNN + action-chunk head, CPU) on LeRobot
    /// datasets; writes a checkpoint folder after every epoch (safetensors weights,
    /// policy.json, loss.png) and resumes where it stopped.
    Train(TrainArgs),
    /// Advantage labels (eq. td_advantage) from a value model, written into a copy of
    /// the dataset as its `advantage` column; the policy then trains conditioned on them.
    Annotate(AnnotateArgs),
    /// Serves a built-in policy checkpoint through the policy bridge (shared memory or
    /// the openpi websocket protocol) until SIGINT / SIGTERM.
    ServePolicy(ServePolicyArgs),
    /// Autonomous evaluation in the twin: the policy alone (no recovery, no operator),
    /// evaluation resets from their own seed stream, N episodes per subtask; writes
    /// report.json and report.md (per-task success, Wilson 95 %, scene mean and SD).
    Eval(EvalArgs),
    /// An RSI round's monitored rollouts: the policy (a checkpoint or a policy server) runs
    /// every subtask under the monitor with Collaborative Error Correction; successful
    /// episodes are kept as a LeRobot dataset up to --retain, every rollout's record (its
    /// final failure attributed) goes to rollouts.jsonl.
    Rollouts(cli::round::RolloutsArgs),
    /// Joins the shards of a sharded `rollouts` run into the folder the one-process run
    /// writes: every record, and the first --retain successes of each subtask, frame for
    /// frame.
    MergeRollouts(cli::round::MergeRolloutsArgs),
    /// An RSI round's attribution: the grid of final failures over the reset ranges and
    /// the next collection distribution (for `collect --distribution`) from a `rollouts`
    /// folder.
    Attribute(cli::round::AttributeArgs),
    /// The RSI loop: R0 demonstrations, then per round monitored rollouts with
    /// Collaborative Error Correction, failure attribution and the grid, new
    /// demonstrations under the adapted distribution, advantage labels, training from the
    /// previous checkpoint and autonomous evaluation; `--static` runs the baseline.
    /// Resumable: a rerun skips every stage whose manifest is valid. Writes
    /// report.md, report.json and report.png.
    Rsi(RsiArgs),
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
    /// Evaluation report tools: `report merge-shards` joins a sharded evaluation.
    Report {
        #[command(subcommand)]
        which: cli::report::ReportCmd,
    },
    /// Scene tools: `scene check` checks a lab's scene subtask by subtask.
    Scene {
        #[command(subcommand)]
        which: cli::scene::SceneCmd,
    },
    /// A stage (`eval`, `collect`, `rollouts`) as shards on a cluster, and their merge: writes a
    /// Slurm job array or a Kubernetes Indexed Job, the merge job and a submit script.
    Cluster {
        #[command(subcommand)]
        which: cli::cluster::ClusterCmd,
    },
    /// The supervisor's workflow (scene check, demonstrations, training, evaluation as
    /// typed skills with validated artifacts and durable jobs): init, plan, run to a
    /// boundary, jobs, logs, cancel. `supervise` offers the same over MCP.
    Workflow {
        #[command(subcommand)]
        which: cli::workflow::WorkflowCmd,
    },
    /// The supervisor as an MCP server over stdin / stdout (the official Rust SDK) for one
    /// run folder: tools to init, plan, start, wait, repair, list, inspect and cancel jobs
    /// and read logs; logs and artifacts as resources.
    Supervise(cli::workflow::SuperviseArgs),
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

fn main() -> ExitCode {
    // Before any thread starts, as glibc asks; see the module for the measured effect.
    let malloc = batch::malloc_tuning::keep_batch_buffers();
    // Parsing starts no thread either, and the thread count has to be in the
    // environment before candle or rayon first read it.
    let cli = Cli::parse();
    // SAFETY: no thread has been started yet (tracing is not initialised either).
    let compute_threads = unsafe { learner::compute_threads::apply(cli.compute_threads) };
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        // Colour codes only on a terminal, not in a log file or a pipe.
        .with_ansi(std::io::stderr().is_terminal())
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .init();
    tracing::debug!(?malloc, compute_threads, "malloc tuning and compute threads");
    let result = match &cli.command {
        Command::Bench { which: Bench::Loop(args) } => cli::bench::bench_loop(args),
        Command::Bench { which: Bench::Sim(args) } => cli::bench::bench_sim(args),
        Command::Sim(args) => cli::sim::sim(args),
        Command::Collect(args) => cli::collect::collect(args),
        Command::Render(args) => cli::sim::render(args),
        Command::Train(args) => cli::learn::train(args),
        Command::Annotate(args) => cli::learn::annotate(args),
        Command::Eval(args) => cli::eval::eval(args),
        Command::Rollouts(args) => cli::round::rollouts(args),
        Command::MergeRollouts(args) => cli::round::merge_rollouts(args),
        Command::Attribute(args) => cli::round::attribute(args),
        Command::Rsi(args) => cli::rsi::rsi(args),
        Command::Bench { which: Bench::Rsi(args) } => cli::rsi::bench_rsi(args),
        Command::ServePolicy(args) => cli::learn::serve_policy(args),
        Command::Dataset { which } => cli::dataset::dataset(which),
        Command::Real2sim { which: Real2Sim::Rectify(args) } => cli::real2sim::real2sim_rectify(args),
        Command::Real2sim { which: Real2Sim::Scene(args) } => cli::real2sim::real2sim_scene(args),
        Command::Bench { which: Bench::Render(args) } => cli::bench::bench_render(args),
        Command::Bench { which: Bench::Record(args) } => cli::bench::bench_record(args),
        Command::Bench { which: Bench::Bridge(args) } => cli::bench::bench_bridge(args),
        Command::Bench { which: Bench::Collect(args) } => cli::bench::bench_collect(args),
        Command::Bench { which: Bench::Learn(args) } => cli::learn::bench_learn(args),
        Command::Kin { which: Kin::Fk(args) } => cli::kin::kin_fk(args),
        Command::Scene { which } => cli::scene::scene(which),
        Command::Cluster { which } => cli::cluster::cluster(which),
        Command::Report { which } => cli::report::report(which),
        Command::Workflow { which } => cli::workflow::workflow(which),
        Command::Supervise(args) => cli::workflow::supervise(args),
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
