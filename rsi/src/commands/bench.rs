//! `embodirsi bench loop|sim|render|record|bridge`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use control::LoopConfig;
use control::rt_setup::RtConfig;
use rsi::bench::control_loop::{self, LoopBenchOptions};

use super::{check_seconds, emit};
use crate::{BenchBridgeArgs, BenchCollectArgs, BenchRecordArgs, BenchRenderArgs, BenchSimArgs, LoopArgs};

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
    let report = control_loop::run(&options)?;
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
    let r = rsi::bench::sim::run(&scene, arm, args.seed, args.seconds)?;
    emit(rsi::bench::sim::table(&r).trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

pub fn bench_render(args: &BenchRenderArgs) -> Result<bool> {
    if args.frames == 0 || args.size == 0 || args.size > 4096 {
        bail!("--frames must be > 0 and --size within 1..=4096");
    }
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let r = rsi::bench::render::run(scene, args.frames, args.size)?;
    emit(rsi::bench::render::table(&r).trim_end());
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
    let options = rsi::bench::record::RecordBenchOptions {
        seconds: args.seconds,
        fps: args.fps,
        height: args.height,
        width: args.width,
        episode_seconds: args.episode_seconds,
        out: out.clone(),
        video: args.video,
    };
    eprintln!("recording {:.1} s of synthetic frames into {} ...", args.seconds, out.display());
    let report = rsi::bench::record::run(&options);
    if temporary {
        let _ = std::fs::remove_dir_all(&out);
    }
    let report = report?;
    emit(rsi::bench::record::table(&report).trim_end());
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
    let r = rsi::bench::bridge::run(args.round_trips)?;
    emit(rsi::bench::bridge::table(&r).trim_end());
    emit(&serde_json::to_string(&r)?);
    Ok(true)
}

pub fn threads(requested: Option<usize>) -> Result<usize> {
    match requested {
        Some(0) => bail!("--threads: 0 is invalid, expected at least 1"),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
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
