//! `embodirsi collect`.

use anyhow::{Context, Result, bail};

use super::emit;
use crate::CollectArgs;

pub fn collect(args: &CollectArgs) -> Result<bool> {
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let arm = sim_twin::ArmKind::from_name(&args.arm).context("--arm")?;
    if !(16..=1024).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 16..=1024 px", args.image_size);
    }
    if args.attempt_factor == 0 {
        bail!("--attempt-factor: 0 is invalid, expected at least 1");
    }
    let threads = super::bench::threads(args.threads)?;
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
        distribution: Default::default(),
        round: 0,
        repair: !args.no_repair,
        perturb_rad: args.perturb_rad,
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
