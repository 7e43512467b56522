//! `embodirsi collect`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use super::emit;

#[derive(clap::Args, Debug)]
pub struct CollectArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    pub(crate) scene: String,
    /// Only this subtask (e.g. S1-2); every subtask of the scene otherwise.
    #[arg(long)]
    pub(crate) task: Option<String>,
    /// Accepted demonstrations per subtask.
    #[arg(long, default_value_t = 10)]
    pub(crate) episodes: usize,
    /// Collection seed: attempt k of task T gets its reset seed from (seed, T, k).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// New dataset folder (must not hold a dataset yet).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Attempts allowed per subtask, as a multiple of --episodes.
    #[arg(long, default_value_t = 3)]
    pub(crate) attempt_factor: usize,
    /// Worker threads for generating and validating (default: all cores). The dataset
    /// does not depend on it.
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Side of the recorded camera images, px.
    #[arg(long, default_value_t = 224)]
    pub(crate) image_size: usize,
    /// Store the cameras as MP4 video (AV1 through ffmpeg) instead of PNG images.
    #[arg(long)]
    pub(crate) video: bool,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// The station file of a lab's own layout (arm model, mounts, table, home pose,
    /// joint limits; `sim_twin::station::file` documents it), instead of the default
    /// Cobot Magic layout of --arm.
    #[arg(long, value_name = "FILE", conflicts_with = "arm")]
    pub(crate) station: Option<PathBuf>,
    /// Collect one shard: this shard's contiguous block of the subtasks (each subtask's
    /// attempts and seeds are its own, so the shards' datasets merged in shard order with
    /// `dataset merge` are the one-machine dataset). Default with --num-shards:
    /// SLURM_ARRAY_TASK_ID, or a Kubernetes Indexed Job's JOB_COMPLETION_INDEX.
    #[arg(long, requires = "num_shards")]
    pub(crate) shard_index: Option<u32>,
    /// Shards the collection is split into (at most one per subtask).
    #[arg(long)]
    pub(crate) num_shards: Option<u32>,
    /// Reject an attempt whose stored program fails on its reset instead of repairing it
    /// (a fresh grasp, or the other arm), so that every demonstration keeps one arm and
    /// grasp per subtask. Fewer resets are then covered (on S3-1, the far end of the
    /// bottle's range).
    #[arg(long)]
    pub(crate) no_repair: bool,
    /// DART-style perturbed demonstrations: each attempt's reach (home to pre-grasp to
    /// grasp) runs with a smooth detour of this standard deviation on each of the moving
    /// arm's six joints, rad, rising once the arm is under way and fading to nothing at
    /// the grasp; the recorded actions stay the program's clean targets, so the policy
    /// sees states off the demonstrated path labelled with the way back. An attempt whose
    /// detour moves an object more than 8 mm is rejected. 0: none.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) perturb_rad: f64,
    /// Draw the resets from this collection distribution (`distribution.json` of
    /// `embodirsi attribute`: the weak cells with probability alpha, p_0 otherwise), as an
    /// RSI round's adaptive collection does; p_0 alone by default.
    #[arg(long, value_name = "FILE")]
    pub(crate) distribution: Option<PathBuf>,
    /// Round number written to the episodes (0: R0's demonstrations).
    #[arg(long, default_value_t = 0)]
    pub(crate) round: u32,
}

/// Most demonstrations per subtask one `collect` makes.
pub const MAX_EPISODES: usize = 100_000;

pub fn collect(args: &CollectArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let station = args.station.as_deref().map(sim_twin::Station::load).transpose().context("--station")?;
    let arm = match &station {
        Some(s) => s.kind,
        None => sim_twin::ArmKind::from_name(&args.arm).context("--arm")?,
    };
    if !(16..=1024).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 16..=1024 px", args.image_size);
    }
    if args.attempt_factor == 0 || args.attempt_factor > 100 {
        bail!("--attempt-factor: {} is invalid, expected 1..=100", args.attempt_factor);
    }
    // Counts size the attempt plan: a bound before anything is allocated for them.
    if !(1..=MAX_EPISODES).contains(&args.episodes) {
        bail!("--episodes: {} is invalid, expected 1..={MAX_EPISODES} per subtask", args.episodes);
    }
    let threads = super::threads(args.threads)?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).context("installing the signal handler")?;
    }
    let options = rsi::collect::run::CollectOptions {
        out: args.out.clone(),
        arm,
        task: args.task.clone(),
        episodes: args.episodes,
        seed: args.seed,
        attempt_factor: args.attempt_factor,
        threads,
        image_size: args.image_size,
        video: args.video,
        distribution: match &args.distribution {
            Some(path) => super::round::read_distribution(path, &scene).context("--distribution")?,
            None => Default::default(),
        },
        round: args.round,
        repair: !args.no_repair,
        perturb_rad: args.perturb_rad,
        station,
        shard: super::shard(args.shard_index, args.num_shards)?,
    };
    let r = rsi::collect::run::collect(scene, &options, &stop)?;
    let mut table =
        format!("{} demonstrations of {} in {} ({:.0} s)\n", r.episodes, r.scene, r.out.display(), r.wall_s);
    table += &format!("{:<8}{:>10}{:>10}  {}\n", "task", "attempts", "accepted", "rejections");
    for t in &r.tasks {
        let rej = t.rejected_by.iter().map(|(k, n)| format!("{k} {n}")).collect::<Vec<_>>().join(", ");
        table += &format!(
            "{:<8}{:>10}{:>10}  {}\n",
            t.task,
            t.attempts,
            t.accepted,
            if rej.is_empty() { "-" } else { &rej }
        );
    }
    table += "every attempt, with its reset and the validator that rejected it: attempts.jsonl in the dataset folder";
    emit(&table);
    emit(&serde_json::to_string(&r)?);
    let short = r.tasks.iter().filter(|t| t.accepted < args.episodes).count();
    if short > 0 {
        eprintln!("warning: {short} subtask(s) have fewer demonstrations than --episodes (attempt budget spent)");
    }
    Ok(true)
}
