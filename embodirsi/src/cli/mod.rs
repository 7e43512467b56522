//! One module per command: each holds its arguments (clap) beside its handler, which
//! checks them and calls the library crates. `main.rs` only parses and dispatches.

pub mod bench;
pub mod cluster;
pub mod collect;
pub mod dataset;
pub mod eval;
pub mod kin;
pub mod learn;
pub mod real2sim;
pub mod report;
pub mod round;
pub mod rsi;
pub mod scene;
pub mod sim;
pub mod workflow;

use anyhow::{Result, bail};

/// Writes one line to stdout; a closed pipe (`| head`) ends the output quietly instead of panicking.
pub fn emit(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
}

/// Checks a `--seconds`-style duration: finite, in (0, 3600] s.
pub fn check_seconds(flag: &str, seconds: f64) -> Result<()> {
    if !seconds.is_finite() || seconds <= 0.0 || seconds > 3600.0 {
        bail!("{flag}: {seconds} is invalid, expected a duration in (0, 3600] s");
    }
    Ok(())
}

/// `--threads`: the count given (at least 1), or every core.
pub fn threads(requested: Option<usize>) -> Result<usize> {
    match requested {
        Some(0) => bail!("--threads: 0 is invalid, expected at least 1"),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

/// `--station FILE`, or the default layout of `--arm`.
pub(crate) fn station(file: Option<&std::path::Path>, arm: &str) -> Result<sim_twin::Station> {
    use anyhow::Context;
    match file {
        Some(path) => sim_twin::Station::load(path).context("--station"),
        None => Ok(sim_twin::Station::new(sim_twin::ArmKind::from_name(arm).context("--arm")?)?),
    }
}

/// `--temporal-ensemble`: the weight decay per 50 Hz step, or `off` (`None`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnsembleFlag(pub Option<f64>);

/// Parses `--temporal-ensemble`.
pub(crate) fn parse_ensemble(s: &str) -> Result<EnsembleFlag, String> {
    if s.eq_ignore_ascii_case("off") {
        return Ok(EnsembleFlag(None));
    }
    match s.parse::<f64>() {
        Ok(m) if m.is_finite() && m >= 0.0 => Ok(EnsembleFlag(Some(m))),
        _ => Err(format!("{s:?} is invalid, expected `off` or a decay per step >= 0 (ACT: 0.01)")),
    }
}

/// The shard to run: `--shard-index`, or the array index a cluster scheduler gives.
pub(crate) fn shard(index: Option<u32>, count: Option<u32>) -> Result<Option<::rsi::shard::Shard>> {
    use anyhow::Context;
    let Some(count) = count else { return Ok(None) };
    let index = match index {
        Some(i) => i,
        None => {
            let from_env = ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"]
                .into_iter()
                .find_map(|k| std::env::var(k).ok().map(|v| (k, v)));
            let Some((name, value)) = from_env else {
                bail!("--num-shards without --shard-index: set it, or run as a Slurm array / Kubernetes Indexed Job")
            };
            value.trim().parse().with_context(|| format!("{name} = {value:?} is not a shard index"))?
        }
    };
    let shard =
        ::rsi::shard::Shard::new(index, count).map_err(|e| anyhow::anyhow!("--shard-index, --num-shards: {e}"))?;
    Ok(Some(shard))
}

/// `--live`, `--live-bind` and `--live-wait` of the commands that show one episode at a
/// time (`eval`, `rollouts`, `rsi`).
#[derive(clap::Args, Debug, Clone)]
pub struct WatchFlags {
    /// Serve a live view for Foxglove (WebSocket: the arms, the objects, cam_high while
    /// watched, the status with the trial): one episode at a time (an evaluation's trial,
    /// a monitored rollout, its corrections shown as `recovery`), paced to real time,
    /// while the other workers run at full speed; the results are those without it.
    #[arg(long)]
    pub(crate) live: bool,
    /// The live view's address (loopback by default; a wider one on purpose only).
    #[arg(long, default_value = "127.0.0.1:8765", requires = "live")]
    pub(crate) live_bind: std::net::SocketAddr,
    /// Seconds the first episode shown waits for a Foxglove client to connect (time to
    /// open it; 0: start at once).
    #[arg(long, default_value_t = 0.0, requires = "live")]
    pub(crate) live_wait: f64,
}

impl WatchFlags {
    /// The live view, when `--live` asks for one, drawing `station()`'s arms.
    pub(crate) fn watch(
        &self,
        station: impl FnOnce() -> Result<sim_twin::Station>,
    ) -> Result<Option<std::sync::Arc<::rsi::eval::watch::Watch>>> {
        if !self.live {
            return Ok(None);
        }
        if !(self.live_wait.is_finite() && (0.0..=3600.0).contains(&self.live_wait)) {
            bail!("--live-wait: {} is invalid, expected 0..=3600 s", self.live_wait);
        }
        let wait = std::time::Duration::from_secs_f64(self.live_wait);
        Ok(Some(std::sync::Arc::new(::rsi::eval::watch::Watch::start(self.live_bind, &station()?, wait)?)))
    }
}
