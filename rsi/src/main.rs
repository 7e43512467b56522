//! `embodirsi`: the EmbodiRSI command line.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;

/// EmbodiRSI: recursive self-improvement of manipulation policies in a simulation
/// twin, and HIL collection and evaluation on a dual-arm ALOHA.
#[derive(Parser, Debug)]
#[command(name = "embodirsi", version)]
pub struct Cli {
    /// Threads one network pass may use (candle's matrix products and the im2col
    /// unfolding; every subcommand, and the processes it starts). Default 1, or
    /// RAYON_NUM_THREADS when set: on a 2-core VM one thread trained an epoch in 0.9x the
    /// wall time and 0.5x the CPU time of two (small batches split poorly), and
    /// evaluation, annotation and collection already run their episodes on parallel
    /// workers. The weights do not depend on it.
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
pub enum Kin {
    /// Prints the gripper pose (tool point between the finger pads) and the flange pose
    /// in the arm's base frame as JSON: position in metres, quaternion (w, x, y, z).
    Fk(FkArgs),
}

#[derive(clap::Args, Debug)]
pub struct FkArgs {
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

/// The RSI loop's settings (shared by `rsi` and `bench rsi`).
#[derive(clap::Args, Debug, Clone)]
pub struct RsiFlags {
    /// Divide the paper's schedule (R0 50, R1 +100 new +50 rollouts, R2 +100 +100 per
    /// subtask) by this (1: the paper's budgets).
    #[arg(long, default_value_t = 10)]
    budget_divisor: usize,
    /// An explicit schedule instead: per round NEW+RETAINED per subtask, R0 first, comma
    /// separated (the paper's: 50+0,100+50,100+100). Overrides --budget-divisor.
    #[arg(long)]
    schedule: Option<String>,
    /// Monitored rollouts per subtask and round, as a multiple of the retained quota.
    #[arg(long, default_value_t = 2)]
    rollout_factor: usize,
    /// Mixture weight alpha of the collection distribution (eq. collection_distribution).
    #[arg(long, default_value_t = 0.5)]
    alpha: f64,
    /// Grid cells per axis (eq. grid_attribution).
    #[arg(long, default_value_t = 3)]
    grid_cells: usize,
    /// Least completed episodes in a cell for it to be selected.
    #[arg(long, default_value_t = 3)]
    grid_min_observations: u32,
    /// Least attributed failures in a cell for it to be selected.
    #[arg(long, default_value_t = 2)]
    grid_min_failures: u32,
    /// Least attribution confidence that counts as a failure of a subject.
    #[arg(long, default_value_t = 0.6)]
    grid_min_confidence: f32,
    /// What a correction provides: continue (the remaining program) or entry-to-grasp.
    #[arg(long, value_enum, default_value_t = rsi::recovery::CorrectionMode::Continue)]
    correction: rsi::recovery::CorrectionMode,
    /// In a correction, the arm that would hold stands aside (up and home on a planned
    /// path, then the rest is planned again) when it is within 1 cm of the object or
    /// blocks every plan. Off by default: it corrects more S3-1 rollouts, but the one
    /// half-budget run with it lost adaptive R2's S3-1 (see docs/rsi-loop.md).
    #[arg(long)]
    stand_aside: bool,
    /// A VLM judge process for failure attribution (JSON lines on stdin/stdout, see
    /// rsi::monitor::judge); the programmatic attributor otherwise.
    #[arg(long)]
    judge: Option<String>,
    /// Evaluation episodes per subtask and round.
    #[arg(long, default_value_t = 10)]
    eval_episodes: u32,
    /// Episode limit of rollouts and evaluation, simulated s.
    #[arg(long, default_value_t = 20.0)]
    max_seconds: f64,
    /// Camera image side of recorded datasets, px.
    #[arg(long, default_value_t = 96)]
    collect_image_size: usize,
    /// Camera image side the policy sees in rollouts and evaluation, px.
    #[arg(long, default_value_t = 96)]
    policy_image_size: usize,
    /// Policy steps (50 Hz) executed from each chunk before the next request, in rollouts
    /// and evaluations, at most the chunk's length (50: whole chunks; openpi's ALOHA
    /// runtime: 25). 10 with --temporal-ensemble 0.01, as `eval` and `bench learn`: on S3,
    /// R0 at the paper's 50 demonstrations per subtask scored 54.0 % so against 37.0 %
    /// every 25 steps without ensembling, the main job's R2 checkpoint 16.0 against 8.0 %.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    replan_steps: u64,
    /// Temporal ensembling (ACT) of the policy's replies in rollouts and evaluations, or
    /// `off`: each step's target is the mean of every reply's prediction for it, the
    /// older weighted exp(-M) per step more than the newer (ACT: 0.01); cleared after a
    /// correction. Meant with a short --replan-steps.
    #[arg(long, value_name = "M|off", default_value = "0.01", value_parser = parse_ensemble)]
    temporal_ensemble: EnsembleFlag,
    /// Policy epochs of each round after R0, which starts from the previous round's
    /// checkpoint (R0 trains --epochs from scratch).
    #[arg(long, default_value_t = 4)]
    finetune_epochs: u32,
    /// Value-model epochs of R0 (0: no advantage labels, every frame positive).
    #[arg(long, default_value_t = 3)]
    value_epochs: u32,
    /// Value-model epochs of each round after R0, which starts from the previous round's
    /// value model.
    #[arg(long, default_value_t = 2)]
    value_finetune_epochs: u32,
    /// Advantage threshold delta per task as this quantile of its advantages.
    #[arg(long, default_value_t = 0.3)]
    advantage_quantile: f64,
    /// Label with the value model alone; by default a correction's frames are positive and
    /// the policy's frames right before a correction negative (RECAP's rule).
    #[arg(long)]
    value_labels_only: bool,
    /// Keep the stages of --out that another build of embodirsi made. By default a rerun
    /// redoes them (and what follows), since the code that made them may differ; with
    /// this, for a change known to leave them as they are, they are kept and the report
    /// names them under "Provenance".
    #[arg(long)]
    reuse_other_builds: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    arm: String,
    #[command(flatten)]
    training: TrainingFlags,
}

#[derive(clap::Args, Debug)]
pub struct RsiArgs {
    /// Scene: s1, s2, s3 or a scene TOML file.
    #[arg(long, default_value = "s3")]
    scene: String,
    /// Rounds after R0.
    #[arg(long, default_value_t = 2)]
    rounds: usize,
    /// The static baseline: matched budgets of new p_0 demonstrations only.
    #[arg(long)]
    r#static: bool,
    /// Output folder (r0/ shared, adaptive/ or static/, reports).
    #[arg(long, default_value = "target/rsi")]
    out: PathBuf,
    #[command(flatten)]
    flags: RsiFlags,
}

#[derive(clap::Args, Debug)]
pub struct BenchRsiArgs {
    /// Scenes, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "s1,s3")]
    scenes: Vec<String>,
    /// Rounds after R0.
    #[arg(long, default_value_t = 2)]
    rounds: usize,
    /// Output folder (one sub-folder per scene; reused on rerun).
    #[arg(long, default_value = "target/bench-rsi")]
    out: PathBuf,
    #[command(flatten)]
    flags: RsiFlags,
}

#[derive(clap::Args, Debug)]
pub struct BenchLearnArgs {
    /// Scene: s1, s2, s3 or a scene TOML file.
    #[arg(long, default_value = "s3")]
    scene: String,
    /// Demonstrations per subtask of each checkpoint, ascending, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "50,200")]
    budgets: Vec<usize>,
    /// Evaluation episodes per subtask (the paper's N).
    #[arg(long, default_value_t = 50)]
    eval_episodes: u32,
    /// Folder for the demonstrations, checkpoints and reports (reused on rerun).
    #[arg(long, default_value = "target/bench-learn")]
    out: PathBuf,
    /// Camera image side of collection and evaluation, px.
    #[arg(long, default_value_t = 96)]
    collect_image_size: usize,
    /// Evaluation episode limit, simulated s.
    #[arg(long, default_value_t = 20.0)]
    max_seconds: f64,
    /// Policy steps (50 Hz) executed from each chunk before the next request, at most the
    /// chunk's length (50: whole chunks; openpi's ALOHA runtime replans every 25 of 50).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    replan_steps: u64,
    /// Temporal ensembling (ACT) of the replies, or `off`: each step's target is the mean
    /// of every reply's prediction for it, the older weighted exp(-M) per step more than
    /// the newer (ACT: 0.01). With --replan-steps 10 it lifted both budgets' checkpoints
    /// of the README's figures (S3: 39.0 -> 59.5 % at 50 demos per subtask).
    #[arg(long, value_name = "M|off", default_value = "0.01", value_parser = parse_ensemble)]
    temporal_ensemble: EnsembleFlag,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    arm: String,
    /// Fine-tune each budget after the first from the previous budget's checkpoint for
    /// this many epochs (into `ckpt-B-finetuned`) instead of training every budget from
    /// scratch for --epochs (default 10), the default since 2026-12-21: with one compute
    /// thread 10 epochs at 200 demonstrations per subtask take 15-16 CPU-min. On S3, 4
    /// epochs fine-tuned from the 50 checkpoint scored 54.5 %, 10 from scratch 59.5 /
    /// 63.0 % (training seeds 0 / 1; another collection).
    #[arg(long, value_name = "EPOCHS")]
    finetune_later: Option<u32>,
    /// Collect DART-style perturbed demonstrations (`collect --perturb-rad`: a smooth
    /// detour of this standard deviation per joint on each reach, rad, the recorded
    /// actions the program's clean targets). 0: none. A folder collected with another
    /// value is refused (give another --out); nothing in it is removed.
    #[arg(long, default_value_t = 0.0)]
    perturb_rad: f64,
    /// Training seed (initialisation, shuffles, shifts), when it should differ from
    /// --seed, which then seeds only the collection and the evaluation resets: a second
    /// training seed on the same demonstrations trains into ckpt-B-train-seed-S/ (and
    /// evaluates into eval-B-train-seed-S/) beside the first's.
    #[arg(long)]
    train_seed: Option<u64>,
    #[command(flatten)]
    training: TrainingFlags,
}

#[derive(clap::Args, Debug)]
pub struct BenchBridgeArgs {
    /// Round trips per transport and image size.
    #[arg(long, default_value_t = 2000)]
    round_trips: usize,
}

#[derive(Subcommand, Debug)]
pub enum DatasetCmd {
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
    /// Exports datasets for training a VLA with openpi or LeRobot: LeRobot v3.0, images
    /// resized with padding to 224 px, each frame's advantage label appended to its
    /// instruction as text (" Advantage: positive" / " Advantage: negative"), each
    /// episode once.
    Export {
        /// Source dataset (repeat for several: a round's demonstrations and rollouts).
        #[arg(long = "dataset", required = true)]
        datasets: Vec<PathBuf>,
        /// New dataset to write.
        #[arg(long)]
        out: PathBuf,
        /// Side of the square output images, px (openpi's ALOHA policies take 224).
        #[arg(long, default_value_t = 224)]
        image_size: usize,
        /// MP4 video (AV1, as LeRobot stores it; needs ffmpeg) instead of PNG images.
        #[arg(long)]
        video: bool,
        /// Keep the plain instructions (the advantage stays only as its column).
        #[arg(long)]
        no_text_condition: bool,
        /// Only episodes marked successful.
        #[arg(long)]
        successful_only: bool,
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
pub enum Real2Sim {
    /// Removes interpenetration from a manifest: Parallel Horizontal Rectification between
    /// support groups, then Adaptive Intra-group Rectification (vertical and horizontal).
    Rectify(RectifyArgs),
    /// Rectifies a manifest and writes it as a twin scene (TOML, mesh objects), ready for
    /// `embodirsi sim --scene` and `embodirsi render --scene`.
    Scene(ManifestSceneArgs),
}

#[derive(clap::Args, Debug)]
pub struct ManifestSceneArgs {
    /// Reconstruction manifest (JSON; meshes relative to it).
    #[arg(long)]
    manifest: PathBuf,
    /// Scene file to write (TOML).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
pub struct RectifyArgs {
    /// Reconstruction manifest (JSON; meshes relative to it).
    #[arg(long)]
    manifest: PathBuf,
    /// Where to write the rectified manifest (JSON); not written when absent.
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
pub struct RenderArgs {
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
pub struct BenchRenderArgs {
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
pub struct SimArgs {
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
    /// An out-of-process policy drives the arms instead of --motion: `shm:NAME` (shared
    /// memory; e.g. `embodirsi-policy --shm NAME`) or `ws://HOST:PORT` (an openpi policy
    /// server). The simulation waits for each chunk, so runs stay deterministic.
    #[arg(long)]
    policy: Option<String>,
    /// What the arms do: hold the home pose, or sway under a scripted chunk policy.
    #[arg(long, value_enum, default_value = "sway")]
    motion: rsi::sim_run::Motion,
    /// Record the run (50 Hz, three cameras) as a LeRobot v3.0 dataset in this new folder.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Side of the recorded camera images, px.
    #[arg(long, default_value_t = 224)]
    image_size: usize,
    /// With --record: store the cameras as MP4 video (AV1 through ffmpeg, as LeRobot
    /// does) instead of PNG images in the parquet files.
    #[arg(long, requires = "record")]
    video: bool,
    /// Also log the run to this MCAP file for Foxglove (joint states, events, object
    /// poses, cam_high at 10 Hz).
    #[arg(long)]
    mcap: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
pub struct BenchSimArgs {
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
pub struct CollectArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    scene: String,
    /// Only this subtask (e.g. S1-2); every subtask of the scene otherwise.
    #[arg(long)]
    task: Option<String>,
    /// Accepted demonstrations per subtask.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Collection seed: attempt k of task T gets its reset seed from (seed, T, k).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// New dataset folder (must not hold a dataset yet).
    #[arg(long)]
    out: PathBuf,
    /// Attempts allowed per subtask, as a multiple of --episodes.
    #[arg(long, default_value_t = 3)]
    attempt_factor: usize,
    /// Worker threads for generating and validating (default: all cores). The dataset
    /// does not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Side of the recorded camera images, px.
    #[arg(long, default_value_t = 224)]
    image_size: usize,
    /// Store the cameras as MP4 video (AV1 through ffmpeg) instead of PNG images.
    #[arg(long)]
    video: bool,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    arm: String,
    /// Reject an attempt whose stored program fails on its reset instead of repairing it
    /// (a fresh grasp, or the other arm), so that every demonstration keeps one arm and
    /// grasp per subtask. Fewer resets are then covered (on S3-1, the far end of the
    /// bottle's range); trained alone on 200 such S3-1 demonstrations the built-in policy
    /// scored 54.0 %, on 200 with their repairs 72.0 % (docs/learner.md)
    #[arg(long)]
    no_repair: bool,
    /// DART-style perturbed demonstrations: each attempt's reach (home to pre-grasp to
    /// grasp) runs with a smooth detour of this standard deviation on each of the moving
    /// arm's six joints, rad, rising once the arm is under way and fading to nothing at
    /// the grasp; the recorded actions stay the program's clean targets, so the policy
    /// sees states off the demonstrated path labelled with the way back. An attempt whose
    /// detour moves an object more than 8 mm is rejected. 0: none (README: at 0.03 and 50
    /// per subtask on S3, 61.5 / 57.0 % for two training seeds against 59.5 / 39.5 %
    /// unperturbed, mostly from S3-3 on the second seed)
    #[arg(long, default_value_t = 0.0)]
    perturb_rad: f64,
}

#[derive(clap::Args, Debug)]
pub struct BenchCollectArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    scene: String,
    /// Only this subtask (e.g. S1-2); all of the scene's otherwise.
    #[arg(long)]
    task: Option<String>,
    /// Attempts per subtask, each with its own reset in the scene's base ranges.
    #[arg(long, default_value_t = 20)]
    attempts: usize,
    /// Collection seed (attempt seeds derive from it, the task and the attempt number).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    arm: String,
    /// Exit with status 1 when a target (>= 90 % acceptance per subtask, >= 60 demos per
    /// core-minute) is missed.
    #[arg(long)]
    check: bool,
    /// Stabilization passes of the twin's physics solver per step. 0 (the twin's default):
    /// a standing bottle keeps rocking; 1 (rapier's default, ~8 % of a step) brings it to
    /// rest, S3-1 from 89 to 91 % and S3-4 from 100 to 68 % (its 5 g wrapper drops).
    #[arg(long, default_value_t = sim_twin::station::DEFAULT_STABILIZATION_ITERATIONS)]
    stabilization_iterations: usize,
}

#[derive(clap::Args, Debug)]
pub struct BenchRecordArgs {
    /// Seconds of recording.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Frames per second.
    #[arg(long, default_value_t = 50)]
    fps: u32,
    /// Image height, px.
    #[arg(long, default_value_t = 480)]
    height: usize,
    /// Image width, px.
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Seconds per episode; each is committed when it ends.
    #[arg(long, default_value_t = 20.0)]
    episode_seconds: f64,
    /// Keep the dataset in this directory (default: a temporary directory, removed afterwards).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Record MP4 video through ffmpeg instead of PNG images.
    #[arg(long)]
    video: bool,
    /// Exit with status 1 when a target (0 dropped frames, writer < 25 % of a core) is missed.
    #[arg(long)]
    check: bool,
}

#[derive(clap::Args, Debug)]
pub struct LoopArgs {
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

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// LeRobot v3.0 dataset to train on (repeat for several: rounds accumulate).
    #[arg(long = "dataset", required = true)]
    datasets: Vec<PathBuf>,
    /// Checkpoint folder to write (must not hold one unless --resume).
    #[arg(long)]
    out: PathBuf,
    /// Continue the checkpoint in --out where it stopped, with its datasets and settings (a
    /// flag asking for another setting is named and refused, not ignored).
    #[arg(long)]
    resume: bool,
    /// Train at most this many epochs now and stop; a later --resume continues the same
    /// learning-rate schedule (time-boxed training on a laptop).
    #[arg(long)]
    stop_after: Option<u32>,
    /// Start from this checkpoint's weights, vocabulary and normalisation (the previous
    /// round's, as the paper's rounds do); the optimizer starts fresh.
    #[arg(long)]
    init: Option<PathBuf>,
    #[command(flatten)]
    training: TrainingFlags,
    /// Threads reading the datasets (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Train on only the first this many successful episodes of each task (a budget over
    /// every --dataset, taken in the order given: the earlier rounds fill it first).
    #[arg(long)]
    per_task: Option<usize>,
    /// Train the task-conditioned value model V(o, l) instead of the policy: on every
    /// episode, failed ones too, to RECAP's target (negative steps to success over
    /// --value-horizon, clamped at -1; -1 throughout a failure).
    #[arg(long)]
    value: bool,
    /// Steps to success that map to value -1 (value model).
    #[arg(long, default_value_t = 1000)]
    value_horizon: usize,
}

/// `--temporal-ensemble`: the weight decay per 50 Hz step, or `off` (`None`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnsembleFlag(pub Option<f64>);

fn parse_ensemble(s: &str) -> Result<EnsembleFlag, String> {
    if s.eq_ignore_ascii_case("off") {
        return Ok(EnsembleFlag(None));
    }
    match s.parse::<f64>() {
        Ok(m) if m.is_finite() && m >= 0.0 => Ok(EnsembleFlag(Some(m))),
        _ => Err(format!("{s:?} is invalid, expected `off` or a decay per step >= 0 (ACT: 0.01)")),
    }
}

/// Image encoders of the built-in policy (`--encoder`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraEncoder {
    /// One encoder over all cameras stacked along the channels.
    Stacked,
    /// One encoder per camera, keypoints in its own image.
    PerCamera,
}

/// How the built-in policy trains (shared by `train` and `bench learn`).
#[derive(clap::Args, Debug, Clone)]
pub struct TrainingFlags {
    /// Epochs in all (a resumed run trains the missing ones); default 20, for `bench
    /// learn` 10 (its first budget's: 15 CPU-min at 50 demos per subtask), and for `rsi`
    /// and `bench rsi` 6 for R0 (later rounds: --finetune-epochs).
    #[arg(long)]
    epochs: Option<u32>,
    /// Samples per Adam update.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Seed of the initialisation and the shuffles.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Side of the square network input, px (camera images are box-filtered to it).
    #[arg(long, default_value_t = 48)]
    image_size: usize,
    /// Cameras stacked into the input, comma separated (the wrist cameras matter: on S3
    /// with 50 demos per subtask, 7.5 % success from cam_high alone, 28.8 % with all three).
    #[arg(long, value_delimiter = ',', default_value = "cam_high,cam_left_wrist,cam_right_wrist")]
    cameras: Vec<String>,
    /// Keypoints (feature maps of the spatial soft-argmax), per encoder.
    #[arg(long, default_value_t = 32)]
    keypoints: usize,
    /// How the cameras reach the keypoints: `stacked` (one encoder over the cameras
    /// stacked along the channels, whose keypoints mix the views) or `per-camera` (an
    /// encoder and --keypoints keypoints in each camera's own image, as robomimic).
    #[arg(long, value_enum, default_value_t = CameraEncoder::Stacked)]
    encoder: CameraEncoder,
    /// Factor on the keypoint coordinates before the head (an object's keypoint moves
    /// about 0.02 of the image's [-1, 1] per cm at 48 px; the joint state is standardised).
    /// Measured on S3 (50 demonstrations per subtask, 10 epochs, training seeds 0 / 1):
    /// 44.0 / 39.0 % at 10, 59.5 / 39.5 % at 1, though S3-1 trained alone on 50 rose from
    /// 42 to 68 % at 10.
    #[arg(long, default_value_t = 1.0)]
    keypoint_gain: f32,
    /// Width of the MLP head.
    #[arg(long, default_value_t = 256)]
    hidden: usize,
    /// Action steps per predicted chunk (50 Hz).
    #[arg(long, default_value_t = 50)]
    horizon: usize,
    /// Take a training sample every this many frames.
    #[arg(long, default_value_t = 4)]
    stride: usize,
    /// Shift each training image by up to this many px per camera, edges replicated
    /// (random-shift augmentation, as DrQ / robomimic; 0: none). Inference never shifts.
    #[arg(long, default_value_t = 3)]
    shift_px: usize,
    /// Which cameras --shift-px moves: `all`, or `wrist` (only the cameras on a hand; a
    /// fixed camera's absolute pixels say where objects are, but on S3 it scored 53.0
    /// against 59.5 % at 50 demonstrations per subtask).
    #[arg(long, value_enum, default_value_t = learner::augment::ShiftCameras::All)]
    shift_cameras: learner::augment::ShiftCameras,
    /// Gaussian noise on the arm joints of every training state, in standard deviations of
    /// each joint over the data (0: none; grippers never; inference never adds it). Against
    /// copying the demonstrations' paths from the state. Measured on S3 (50 demonstrations
    /// per subtask, 10 epochs, training seeds 0 / 1): 51.0 / 43.0 % at 0.1 against 59.5 /
    /// 39.5 % without, 49.5 % at 0.3 (seed 0); it shifts where S3-1 fails, not how often.
    #[arg(long, default_value_t = 0.0)]
    state_noise: f32,
    /// Factor on the two grippers' terms of the policy's L1 action loss (1: every joint
    /// alike, checkpoints before 2026-12-21). A gripper shut half a second early costs the
    /// loss little and the episode everything: on S3 some initialisations close above the
    /// snack bag (S3-3) before the arm has come down. Measured on S3: at 50 demonstrations
    /// per subtask 69.0 / 60.5 % (training seeds 0 / 1) against 44.0 / 38.0 % at 1; the
    /// main job's R2 checkpoint 22.5 % against 11.0 % (50 episodes per subtask).
    #[arg(long, default_value_t = 5.0)]
    gripper_weight: f32,
    /// Give the policy the time since the episode started as an input, as checkpoints
    /// before this flag had (value models always have it). Off by default: on S3 at 50
    /// demonstrations per subtask, 41.5 % success with it, 45.0 % without.
    #[arg(long)]
    time_input: bool,
    /// Learning-rate schedule over the epochs: `cosine` (down to 5 % of --lr at the last
    /// update) or `constant`.
    #[arg(long, value_enum, default_value_t = learner::augment::LrSchedule::Cosine)]
    lr_schedule: learner::augment::LrSchedule,
    /// Predict each arm joint's target relative to the joint state the policy is asked
    /// in (openpi's delta actions for ALOHA; the grippers stay absolute) instead of the
    /// absolute joint targets ACT predicts. A fine-tune keeps its start's choice.
    #[arg(long)]
    delta_actions: bool,
}

#[derive(clap::Args, Debug)]
pub struct AnnotateArgs {
    /// Dataset to label (left unchanged).
    #[arg(long)]
    dataset: PathBuf,
    /// Value checkpoint (`embodirsi train --value`).
    #[arg(long)]
    value: PathBuf,
    /// The annotated copy to write.
    #[arg(long)]
    out: PathBuf,
    /// Look-ahead n of eq. td_advantage, steps (paper: 50).
    #[arg(long, default_value_t = 50)]
    lookahead: usize,
    /// delta per task as this quantile of the task's advantages (0.7: top 30 % positive).
    #[arg(long, default_value_t = 0.7, conflicts_with = "delta")]
    quantile: f64,
    /// A fixed delta for every task instead of a quantile.
    #[arg(long)]
    delta: Option<f64>,
    /// Label with the value model alone; by default a correction's or an operator's frames
    /// are positive and the policy's frames right before them negative (RECAP's rule).
    #[arg(long)]
    value_labels_only: bool,
}

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Scene id (s1, s2, s3) or a scene TOML file.
    #[arg(long)]
    scene: String,
    /// The policy: a built-in checkpoint folder, `ws://HOST:PORT` (an openpi policy
    /// server, e.g. a pi0.5 one) or `shm:NAME` (a shared-memory policy service).
    #[arg(long)]
    policy: String,
    /// Subtasks to evaluate, comma separated (default: all of the scene's).
    #[arg(long, value_delimiter = ',')]
    task: Vec<String>,
    /// Episodes per subtask.
    #[arg(long, default_value_t = 50)]
    episodes: u32,
    /// Seed of the evaluation resets (their stream never meets collection's).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder for report.json and report.md.
    #[arg(long)]
    out: PathBuf,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    arm: String,
    /// Give up on an episode after this many simulated seconds.
    #[arg(long, default_value_t = 20.0)]
    max_seconds: f64,
    /// Camera image side, px.
    #[arg(long, default_value_t = 224)]
    image_size: usize,
    /// Policy steps (50 Hz) executed from each chunk before the next request, at most the
    /// chunk's length (default: 10 for a built-in checkpoint, with --temporal-ensemble;
    /// the whole chunk for a remote policy; openpi's ALOHA runtime replans every 25 of 50).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    replan_steps: Option<u64>,
    /// Temporal ensembling (ACT) of the replies, or `off`: each step's target is the mean
    /// of every reply's prediction for it, the older weighted exp(-M) per step more than
    /// the newer (ACT: 0.01). Default: 0.01 for a built-in checkpoint (on S3 it lifts
    /// the README's 50-demonstration checkpoint from 39.0 % on whole chunks to 59.5 %
    /// asked every 10 steps), off for a remote policy (it is not openpi's runtime).
    #[arg(long, value_name = "M|off", value_parser = parse_ensemble)]
    temporal_ensemble: Option<EnsembleFlag>,
    /// Parallel episodes (built-in checkpoints; a remote policy is asked one at a time).
    #[arg(long)]
    threads: Option<usize>,
    /// API key for an openpi server (`Authorization: Api-Key`).
    #[arg(long)]
    api_key: Option<String>,
    /// Append " Advantage: positive" to the prompt, for a VLA trained on `dataset export`'s
    /// text-conditioned instructions (our own policies read the advantage flag that every
    /// observation carries; a stock openpi server sees only the prompt).
    #[arg(long)]
    advantage_text: bool,
}

#[derive(clap::Args, Debug)]
pub struct ServePolicyArgs {
    /// Checkpoint folder written by `embodirsi train`.
    #[arg(long)]
    ckpt: PathBuf,
    /// `ipc` (iceoryx2 shared memory, the loop's default) or `websocket` (openpi).
    #[arg(long, default_value = "ipc")]
    transport: String,
    /// Shared-memory service name (ipc): the loop connects with `--policy shm:NAME`.
    #[arg(long, default_value = "embodirsi")]
    name: String,
    /// Address to listen on (websocket): clients connect to `ws://ADDR`.
    #[arg(long, default_value = "127.0.0.1:8000")]
    addr: String,
    /// Require `Authorization: Api-Key <KEY>` (websocket).
    #[arg(long)]
    api_key: Option<String>,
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
        Command::Bench { which: Bench::Loop(args) } => commands::bench::bench_loop(args),
        Command::Bench { which: Bench::Sim(args) } => commands::bench::bench_sim(args),
        Command::Sim(args) => commands::sim::sim(args),
        Command::Collect(args) => commands::collect::collect(args),
        Command::Render(args) => commands::sim::render(args),
        Command::Train(args) => commands::learn::train(args),
        Command::Annotate(args) => commands::learn::annotate(args),
        Command::Eval(args) => commands::eval::eval(args),
        Command::Rsi(args) => commands::rsi::rsi(args),
        Command::Bench { which: Bench::Rsi(args) } => commands::rsi::bench_rsi(args),
        Command::ServePolicy(args) => commands::learn::serve_policy(args),
        Command::Dataset { which } => commands::dataset::dataset(which),
        Command::Real2sim { which: Real2Sim::Rectify(args) } => commands::real2sim::real2sim_rectify(args),
        Command::Real2sim { which: Real2Sim::Scene(args) } => commands::real2sim::real2sim_scene(args),
        Command::Bench { which: Bench::Render(args) } => commands::bench::bench_render(args),
        Command::Bench { which: Bench::Record(args) } => commands::bench::bench_record(args),
        Command::Bench { which: Bench::Bridge(args) } => commands::bench::bench_bridge(args),
        Command::Bench { which: Bench::Collect(args) } => commands::bench::bench_collect(args),
        Command::Bench { which: Bench::Learn(args) } => commands::learn::bench_learn(args),
        Command::Kin { which: Kin::Fk(args) } => commands::kin::kin_fk(args),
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

#[cfg(test)]
mod tests {
    use super::*;

    fn rsi_flags(args: &[&str]) -> RsiFlags {
        let cli = Cli::try_parse_from([&["embodirsi", "rsi"], args].concat()).expect("parses");
        match cli.command {
            Command::Rsi(a) => a.flags,
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn the_loop_re_asks_every_10_steps_unless_told_otherwise() {
        assert_eq!(rsi_flags(&[]).replan_steps, 10);
        assert_eq!(rsi_flags(&["--replan-steps", "50"]).replan_steps, 50);
        assert!(Cli::try_parse_from(["embodirsi", "rsi", "--replan-steps", "0"]).is_err());
    }

    #[test]
    fn temporal_ensembling_is_a_decay_or_off() {
        assert_eq!(rsi_flags(&[]).temporal_ensemble, EnsembleFlag(Some(0.01)));
        assert_eq!(rsi_flags(&["--temporal-ensemble", "off"]).temporal_ensemble, EnsembleFlag(None));
        assert_eq!(rsi_flags(&["--temporal-ensemble", "0.02"]).temporal_ensemble, EnsembleFlag(Some(0.02)));
        for bad in ["-0.1", "nan", "soon"] {
            let e = Cli::try_parse_from(["embodirsi", "rsi", &format!("--temporal-ensemble={bad}")]).unwrap_err();
            assert!(e.to_string().contains("expected `off` or a decay"), "{bad}: {e}");
        }
        let cli = Cli::try_parse_from(["embodirsi", "bench", "learn"]).expect("parses");
        let text = format!("{:?}", cli.command);
        assert!(text.contains("replan_steps: 10") && text.contains("EnsembleFlag(Some(0.01))"), "{text}");
        let cli = Cli::try_parse_from(["embodirsi", "bench", "learn", "--temporal-ensemble", "off"]).expect("parses");
        assert!(format!("{:?}", cli.command).contains("EnsembleFlag(None)"));
    }
}
