//! `embodirsi bench loop`: the real fixed-rate loop against a naive sleep loop, in one run.
//!
//! Both loops run the same [`ControlLoop`] tick against an [`IdealRobot`], with a
//! policy thread sending 50-step chunks and a recorder thread draining tick
//! records and events, so the tick does the work it does in production. They
//! differ only in pacing: the real loop uses [`WallClockPacer`] (absolute
//! deadlines, timer slack 1 ns, a short spin) after [`rt_setup::apply`]; the
//! baseline sleeps `period - elapsed` with `std::thread::sleep`, as a first
//! attempt would.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use crate::pacer::{TickStart, monotonic_now_ns};
use crate::rt_setup::{self, RtConfig, RtReport};
use crate::{
    ActionChunk, ClientPorts, ControlInput, ControlLoop, IdealRobot, JointVector, LoopChannels, LoopSettings,
    LoopTiming, Robot, WallClockPacer,
};
use serde::Serialize;

/// A benchmark's result: its figures, or what stopped it.
pub type BenchResult<T> = Result<T, Box<dyn std::error::Error + Send + Sync>>;

/// What to run.
#[derive(Clone, Debug)]
pub struct LoopBenchOptions {
    /// Validated loop settings (the rate is the loop's).
    pub settings: LoopSettings,
    /// Seconds each loop runs.
    pub seconds: f64,
    /// Spin before each deadline, ns.
    pub spin_ns: u64,
    /// Real-time setup of the real loop's thread.
    pub rt: RtConfig,
}

/// Figures of one loop.
#[derive(Clone, Debug, Serialize)]
pub struct LoopFigures {
    /// Ticks run.
    pub ticks: u64,
    /// Median |period - nominal|, us.
    pub p50_period_error_us: f64,
    /// 99th percentile |period - nominal|, us.
    pub p99_period_error_us: f64,
    /// Largest |period - nominal|, us.
    pub max_period_error_us: f64,
    /// Ticks whose work ended after the next deadline.
    pub overruns: u64,
    /// Deadlines skipped after overruns.
    pub skipped_ticks: u64,
    /// Worst start past the deadline, us.
    pub worst_lateness_us: f64,
    /// Median compute time of a tick, us.
    pub p50_compute_us: f64,
    /// 99th percentile compute time, us.
    pub p99_compute_us: f64,
    /// Largest compute time, us.
    pub max_compute_us: f64,
    /// Measured rate over the run, Hz.
    pub achieved_rate_hz: f64,
    /// Tick records the recorder thread received.
    pub records_received: u64,
    /// Tick records dropped (queue full).
    pub records_dropped: u64,
}

/// Result of the benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct LoopBenchReport {
    /// Nominal rate, Hz.
    pub rate_hz: f64,
    /// Seconds per loop.
    pub seconds: f64,
    /// Spin window, us.
    pub spin_us: f64,
    /// The real loop.
    pub realtime: LoopFigures,
    /// The naive relative-sleep loop.
    pub baseline: LoopFigures,
    /// baseline p99 / real p99 period error.
    pub p99_period_error_ratio: f64,
    /// What the real-time setup achieved.
    pub rt_setup: RtReport,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn figures(t: &LoopTiming, ticks: u64, elapsed_s: f64, received: u64, dropped: u64) -> LoopFigures {
    LoopFigures {
        ticks,
        p50_period_error_us: us(t.period_error.quantile_ns(0.5)),
        p99_period_error_us: us(t.period_error.quantile_ns(0.99)),
        max_period_error_us: us(t.period_error.max_ns()),
        overruns: t.overruns,
        skipped_ticks: t.skipped_ticks,
        worst_lateness_us: us(t.worst_lateness_ns()),
        p50_compute_us: us(t.compute.quantile_ns(0.5)),
        p99_compute_us: us(t.compute.quantile_ns(0.99)),
        max_compute_us: us(t.compute.max_ns()),
        achieved_rate_hz: if elapsed_s > 0.0 { ticks as f64 / elapsed_s } else { 0.0 },
        records_received: received,
        records_dropped: dropped,
    }
}

fn home() -> JointVector {
    JointVector::from_arms([0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5], [0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5])
}

fn sway_chunk(start_step: u64) -> ActionChunk {
    let mut targets = [home(); 50];
    for (i, t) in targets.iter_mut().enumerate() {
        let phase = (start_step + i as u64) as f64 * 0.05;
        for j in 0..14 {
            t[j] += 0.2 * (phase + j as f64).sin();
        }
    }
    // 50 targets always fit a chunk.
    ActionChunk::from_slice(start_step, &targets).unwrap_or_else(|_| unreachable!())
}

/// The policy and recorder threads around a loop: chunks every 25 policy steps, records drained at 100 Hz.
fn run_clients(client: ClientPorts<'_>, stop: &AtomicBool, policy_step: &AtomicU64, received: &AtomicU64) {
    let ClientPorts { mut records, mut events, mut policy_chunks, mut inputs, .. } = client;
    thread::scope(|s| {
        s.spawn(move || {
            let _ = inputs.enqueue(ControlInput::StartPolicy);
            let mut next = 0;
            while !stop.load(Ordering::Relaxed) {
                let step = policy_step.load(Ordering::Relaxed);
                if step + 5 >= next {
                    let _ = policy_chunks.enqueue(sway_chunk(step));
                    next = step + 25;
                }
                thread::sleep(Duration::from_millis(5));
            }
        });
        s.spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                while let Some(r) = records.dequeue() {
                    policy_step.store(r.policy_step, Ordering::Relaxed);
                    received.fetch_add(1, Ordering::Relaxed);
                }
                while events.dequeue().is_some() {}
                thread::sleep(Duration::from_millis(10));
            }
        });
    });
}

/// How a loop is paced.
enum Pacing {
    Realtime { spin_ns: u64, rt: RtConfig },
    NaiveSleep,
}

fn run_one(settings: &LoopSettings, seconds: f64, pacing: Pacing) -> BenchResult<(LoopFigures, Option<RtReport>)> {
    let mut channels = Box::new(LoopChannels::new());
    let (ports, client) = channels.split();
    let stop = AtomicBool::new(false);
    let policy_step = AtomicU64::new(0);
    let received = AtomicU64::new(0);
    let mut robot = IdealRobot::new(home());
    robot.enable().map_err(|e| format!("{e}"))?;
    let initial = robot.read_state().map_err(|e| format!("{e}"))?;
    let period = settings.period_ns;
    let ticks = (seconds * 1e9 / period as f64).ceil() as u64;

    let (timing, ran, elapsed, dropped, report) = thread::scope(|s| {
        let clients = s.spawn(|| run_clients(client, &stop, &policy_step, &received));
        let looped = s.spawn(|| {
            let mut cl = ControlLoop::new(settings.clone(), ports, &initial);
            let mut timing = LoopTiming::default();
            let mut t0 = Instant::now();
            let report = match pacing {
                Pacing::Realtime { spin_ns, rt } => {
                    let report = rt_setup::apply(&rt);
                    t0 = Instant::now();
                    let mut pacer = WallClockPacer::new(period, spin_ns);
                    cl.run(&mut robot, &mut pacer, &stop, Some(ticks), &mut timing);
                    Some(report)
                }
                Pacing::NaiveSleep => {
                    let mut prev = monotonic_now_ns();
                    for tick in 0..ticks {
                        let start_ns = monotonic_now_ns();
                        let start = TickStart { tick, deadline_ns: prev + period, start_ns, skipped: 0 };
                        cl.tick(&mut robot, &start);
                        let end = monotonic_now_ns();
                        // Relative pacing has no absolute deadline: "due" is one period after the last start.
                        timing.record(&TickStart { deadline_ns: start_ns.min(prev + period), ..start }, period, end);
                        prev = start_ns;
                        let spent = end - start_ns;
                        if spent < period {
                            thread::sleep(Duration::from_nanos(period - spent));
                        }
                    }
                    None
                }
            };
            let elapsed = t0.elapsed().as_secs_f64();
            stop.store(true, Ordering::Relaxed);
            (timing, ticks, elapsed, cl.records_dropped(), report)
        });
        let out = looped.join();
        stop.store(true, Ordering::Relaxed);
        let _ = clients.join();
        out
    })
    .map_err(|_| "the loop thread panicked")?;
    let received = received.load(Ordering::Relaxed);
    Ok((figures(&timing, ran, elapsed, received, dropped), report))
}

/// Runs the real loop, then the baseline, and reports both.
pub fn run(options: &LoopBenchOptions) -> BenchResult<LoopBenchReport> {
    let s = &options.settings;
    let (realtime, report) = run_one(s, options.seconds, Pacing::Realtime { spin_ns: options.spin_ns, rt: options.rt })
        .map_err(|e| format!("running the real-time loop: {e}"))?;
    let (baseline, _) =
        run_one(s, options.seconds, Pacing::NaiveSleep).map_err(|e| format!("running the baseline loop: {e}"))?;
    let ratio = if realtime.p99_period_error_us > 0.0 {
        baseline.p99_period_error_us / realtime.p99_period_error_us
    } else {
        f64::INFINITY
    };
    Ok(LoopBenchReport {
        rate_hz: 1e9 / s.period_ns as f64,
        seconds: options.seconds,
        spin_us: us(options.spin_ns),
        realtime,
        baseline,
        p99_period_error_ratio: ratio,
        rt_setup: report.unwrap_or_else(|| rt_setup::apply(&RtConfig::default())),
    })
}

/// The readable table.
pub fn table(r: &LoopBenchReport) -> String {
    let mut out = String::new();
    let row = |name: &str, f: &dyn Fn(&LoopFigures) -> String| {
        format!("{name:<28}{:>16}{:>16}\n", f(&r.realtime), f(&r.baseline))
    };
    out += &format!(
        "control loop at {:.0} Hz for {:.1} s per loop (spin {:.0} us)\nreal-time setup: {}\n\n",
        r.rate_hz, r.seconds, r.spin_us, r.rt_setup
    );
    out += &format!("{:<28}{:>16}{:>16}\n", "", "real-time loop", "naive sleep");
    out += &row("ticks", &|f| f.ticks.to_string());
    out += &row("achieved rate (Hz)", &|f| format!("{:.1}", f.achieved_rate_hz));
    out += &row("period error p50 (us)", &|f| format!("{:.2}", f.p50_period_error_us));
    out += &row("period error p99 (us)", &|f| format!("{:.2}", f.p99_period_error_us));
    out += &row("period error max (us)", &|f| format!("{:.1}", f.max_period_error_us));
    out += &row("overruns", &|f| f.overruns.to_string());
    out += &row("skipped ticks", &|f| f.skipped_ticks.to_string());
    out += &row("worst lateness (us)", &|f| format!("{:.1}", f.worst_lateness_us));
    out += &row("compute p50 (us)", &|f| format!("{:.2}", f.p50_compute_us));
    out += &row("compute p99 (us)", &|f| format!("{:.2}", f.p99_compute_us));
    out += &row("compute max (us)", &|f| format!("{:.1}", f.max_compute_us));
    out += &row("records received / dropped", &|f| format!("{}/{}", f.records_received, f.records_dropped));
    out += &format!(
        "\np99 period error: baseline / real-time = {:.1}x (target >= 20x); real-time p99 {:.2} us (target <= 10 us)\n",
        r.p99_period_error_ratio, r.realtime.p99_period_error_us
    );
    out
}
