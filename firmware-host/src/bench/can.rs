//! `firmware-host bench` (no subcommand): the CAN path's figures.
//!
//! 1. Command-to-feedback latency over the emulated bus: the host sends a joint-target
//!    frame and a device thread answers it with a joint-feedback frame, as an arm
//!    answers; the round trip is timed per frame (p50 / p99 / max).
//! 2. Loop rates with both arms: the driver and the loop (wall-clock pacer) against the
//!    real-time emulator, per rate: ticks that missed their deadline, faults, frames per
//!    second on each bus, and the bus load those frames would put on a 1 Mbit/s bus at
//!    worst-case bit stuffing (135 bits per 8-byte frame: ~7400 frames/s) and without
//!    stuffing (111 bits: ~9000 frames/s).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use control::{ControlLoop, LoopChannels, LoopConfig, Robot, WallClockPacer};
use firmware_host::can::emulated::{EmulatedBus, Side};
use firmware_host::can::{CanBus, Incoming};
use firmware_host::driver::{DriverClock, DriverConfig, PiperStation};
use firmware_host::emulator::{Emulator, EmulatorSettings};
use firmware_host::protocol::{CanFrame, Message, decode};
use firmware_host::session::{self, SessionParts, WaypointScript};
use serde::Serialize;

use super::percentile;
use crate::emit;

/// Bits of an 8-byte standard frame at worst-case stuffing and without stuffing.
const WORST_BITS: f64 = 135.0;
const NOMINAL_BITS: f64 = 111.0;

#[derive(Serialize)]
struct RateRow {
    rate_hz: f64,
    ticks: u64,
    late_ticks: u64,
    faults: String,
    frames_per_s_per_bus: f64,
    load_worst_percent: f64,
    load_nominal_percent: f64,
    sustained: bool,
}

#[derive(Serialize)]
struct Report {
    round_trips: usize,
    latency_p50_us: f64,
    latency_p99_us: f64,
    latency_max_us: f64,
    rates: Vec<RateRow>,
    highest_sustained_hz: Option<f64>,
    budget_frames_per_s_worst: f64,
    budget_frames_per_s_nominal: f64,
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("fh-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn latency(round_trips: usize) -> Result<Vec<f64>> {
    let dir = scratch("latency");
    let mut host = EmulatedBus::open(&dir, "can0", Side::Host)?;
    let mut dev = EmulatedBus::open(&dir, "can0", Side::Device)?;
    let done = Arc::new(AtomicBool::new(false));
    let stop = done.clone();
    let answer = std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            if let Ok(Some(Incoming::Data(f))) = dev.recv_timeout(Duration::from_millis(50))
                && let Ok(Some(Message::JointTarget { pair, mdeg })) = decode(&f)
            {
                let _ = dev.send(&Message::JointFeedback { pair, mdeg }.encode());
                let _ = dev.flush();
            }
        }
    });
    let mut out = Vec::with_capacity(round_trips);
    for i in 0..round_trips as i32 {
        let frame: CanFrame = Message::JointTarget { pair: 0, mdeg: [i, -i] }.encode();
        let t0 = Instant::now();
        host.send(&frame)?;
        host.flush()?;
        loop {
            match host.try_recv()? {
                Some(Incoming::Data(f))
                    if decode(&f) == Ok(Some(Message::JointFeedback { pair: 0, mdeg: [i, -i] })) =>
                {
                    break;
                }
                _ if t0.elapsed() > Duration::from_secs(1) => return Err(anyhow!("no answer to round trip {i}")),
                _ => std::hint::spin_loop(),
            }
        }
        out.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    done.store(true, Ordering::Relaxed);
    let _ = answer.join();
    out.sort_by(f64::total_cmp);
    Ok(out)
}

fn rate_row(rate_hz: f64, seconds: f64) -> Result<RateRow> {
    let dir = scratch(&format!("rate-{rate_hz}"));
    let twin = sim_twin::Twin::new(sim_twin::Scene::load("s1")?, sim_twin::Station::new(sim_twin::ArmKind::Piper)?, 0)?;
    let mut emulator = Emulator::new(twin, &dir, ["can0", "can1"], EmulatorSettings::default(), false)?;
    let stop_emulator = Arc::new(AtomicBool::new(false));
    let flag = stop_emulator.clone();
    let emu = std::thread::spawn(move || emulator.run_realtime(&flag, None));
    let left = EmulatedBus::open(&dir, "can0", Side::Host)?;
    let right = EmulatedBus::open(&dir, "can1", Side::Host)?;
    let mut station = PiperStation::new(left, right, DriverConfig::default(), DriverClock::Monotonic);
    let started = station.startup(3_000_000_000);
    let row = match started {
        Err(e) => Err(anyhow!("startup at {rate_hz} Hz: {e}")),
        Ok(()) => {
            let config = LoopConfig { rate_hz, ..LoopConfig::default() };
            let settings = config.validate()?;
            let initial = station.read_state().map_err(|e| anyhow!("{e}"))?;
            let before = station.counters();
            let mut channels = Box::new(LoopChannels::new());
            let (ports, mut client) = channels.split();
            let mut cl = ControlLoop::new(settings.clone(), ports, &initial);
            let mut pacer = WallClockPacer::new(settings.period_ns, 300_000.min(settings.period_ns / 2));
            let ticks = (seconds * rate_hz).round() as u64;
            let r = session::run_threaded(
                SessionParts { cl: &mut cl, client: &mut client, robot: &mut station, pacer: &mut pacer },
                &WaypointScript::default(),
                session::Peripherals::default(),
                initial.position,
                Some(ticks),
                &AtomicBool::new(false),
                |_| {},
                |_, _| {},
                None,
            );
            let after = station.counters();
            let frames = |i: usize| {
                (after[i].rx_frames + after[i].tx_frames - before[i].rx_frames - before[i].tx_frames) as f64 / seconds
            };
            let per_bus = frames(0).max(frames(1));
            let worst = per_bus * WORST_BITS / 1e4;
            Ok(RateRow {
                rate_hz,
                ticks: r.ticks,
                late_ticks: r.late_ticks,
                sustained: r.fault_bits == 0 && (r.late_ticks as f64) < 0.001 * r.ticks as f64 && worst <= 100.0,
                faults: r.faults_seen,
                frames_per_s_per_bus: per_bus,
                load_worst_percent: worst,
                load_nominal_percent: per_bus * NOMINAL_BITS / 1e4,
            })
        }
    };
    stop_emulator.store(true, Ordering::Relaxed);
    let _ = emu.join();
    row
}

/// Runs both parts and prints the table, then one JSON line.
pub fn run(round_trips: usize, seconds: f64, rates: &[f64]) -> Result<bool> {
    eprintln!("timing {round_trips} round trips over the emulated bus ...");
    let lat = latency(round_trips)?;
    let mut rows = Vec::new();
    for &rate in rates {
        eprintln!("running the loop at {rate} Hz against the emulator for {seconds} s ...");
        rows.push(rate_row(rate, seconds)?);
    }
    let report = Report {
        round_trips,
        latency_p50_us: percentile(&lat, 0.5),
        latency_p99_us: percentile(&lat, 0.99),
        latency_max_us: *lat.last().unwrap_or(&0.0),
        highest_sustained_hz: rows.iter().filter(|r| r.sustained).map(|r| r.rate_hz).reduce(f64::max),
        rates: rows,
        budget_frames_per_s_worst: 1e6 / WORST_BITS,
        budget_frames_per_s_nominal: 1e6 / NOMINAL_BITS,
    };
    let mut t = format!(
        "command-to-feedback over the emulated bus ({} round trips): p50 {:.1} us, p99 {:.1} us, max {:.1} us\n\n\
         {:>9} {:>8} {:>6} {:>16} {:>14} {:>14} {:>10}  faults\n",
        round_trips,
        report.latency_p50_us,
        report.latency_p99_us,
        report.latency_max_us,
        "rate Hz",
        "ticks",
        "late",
        "frames/s/bus",
        "load worst %",
        "load nom. %",
        "sustained",
    );
    for r in &report.rates {
        t += &format!(
            "{:>9.0} {:>8} {:>6} {:>16.0} {:>14.1} {:>14.1} {:>10}  {}\n",
            r.rate_hz,
            r.ticks,
            r.late_ticks,
            r.frames_per_s_per_bus,
            r.load_worst_percent,
            r.load_nominal_percent,
            r.sustained,
            r.faults
        );
    }
    t += &format!(
        "\nbus budget at 1 Mbit/s: {:.0} frames/s (worst-case stuffing) .. {:.0} (none); highest rate sustained with \
         both arms: {}\n",
        report.budget_frames_per_s_worst,
        report.budget_frames_per_s_nominal,
        report.highest_sustained_hz.map_or("none".into(), |r| format!("{r:.0} Hz"))
    );
    emit(t.trim_end());
    emit(&serde_json::to_string(&report)?);
    Ok(true)
}
