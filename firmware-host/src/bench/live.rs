//! `firmware-host bench live`: what the live view costs the loop. The driver and the
//! wall-clock loop against the real-time emulator, one run after another in one process:
//! without the live view, with it and no client, with a client that reads every message
//! (joint states at 50 Hz, events, status), and with one that subscribes and never reads.
//! Per run: the period error of the ticks (|start-to-start - period|, p50 / p99 / max),
//! late ticks, and what the live view queued, dropped and published.

use std::net::TcpStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use control::{ControlLoop, LoopChannels, LoopConfig, Robot, WallClockPacer};
use firmware_host::can::emulated::{EmulatedBus, Side};
use firmware_host::driver::{DriverClock, DriverConfig, PiperStation};
use firmware_host::emulator::{Emulator, EmulatorSettings};
use firmware_host::session::{self, SessionParts, WaypointScript};
use serde::Serialize;

use super::percentile;
use crate::emit;

/// The kinds of run, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
enum Setup {
    NoLiveView,
    NoClient,
    Reading,
    Stalled,
}

#[derive(Serialize)]
struct Row {
    run: Setup,
    ticks: u64,
    late_ticks: u64,
    period_error_p50_us: f64,
    period_error_p99_us: f64,
    period_error_max_us: f64,
    live: Option<live::LiveStats>,
    client_messages: Option<u64>,
}

/// A Foxglove WebSocket client on loopback (the SDK's `foxglove.sdk.v1`): subscribes to
/// every channel it is told of and reads (counting messages), or, stalled, stops reading
/// once subscribed.
fn client(port: u16, read: bool, stop: Arc<AtomicBool>, count: Arc<AtomicU64>) -> Result<std::thread::JoinHandle<()>> {
    let stream = TcpStream::connect(("127.0.0.1", port)).context("connecting to the live view")?;
    stream.set_read_timeout(Some(Duration::from_millis(100)))?;
    let mut request = tungstenite::client::IntoClientRequest::into_client_request(format!("ws://127.0.0.1:{port}"))?;
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse()?);
    let (mut ws, _) =
        tungstenite::client::client(request, stream).map_err(|e| anyhow!("the live view's handshake: {e}"))?;
    Ok(std::thread::spawn(move || {
        let mut next_id = 0;
        while !stop.load(Ordering::Relaxed) {
            match ws.read() {
                Ok(tungstenite::Message::Text(t)) => {
                    let Ok(v) = serde_json::from_str::<serde_json::Value>(&t) else { continue };
                    if v["op"] != "advertise" {
                        continue;
                    }
                    let subscriptions: Vec<_> = v["channels"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|c| {
                            next_id += 1;
                            serde_json::json!({"id": next_id, "channelId": c["id"]})
                        })
                        .collect();
                    let m = serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
                    let _ = ws.send(tungstenite::Message::Text(m.to_string().into()));
                    if !read {
                        // Hold the connection open and never read again.
                        while !stop.load(Ordering::Relaxed) {
                            std::thread::sleep(Duration::from_millis(50));
                        }
                        return;
                    }
                }
                Ok(tungstenite::Message::Binary(_)) => {
                    count.fetch_add(1, Ordering::Relaxed);
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                Err(_) => return,
            }
        }
    }))
}

fn one_run(kind: Setup, rate_hz: f64, seconds: f64) -> Result<Row> {
    let dir = std::env::temp_dir().join(format!("fh-bench-live-{kind:?}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let arms = sim_twin::Station::new(sim_twin::ArmKind::Piper)?;
    let twin = sim_twin::Twin::new(sim_twin::Scene::load("s1")?, arms.clone(), 0)?;
    let mut emulator = Emulator::new(twin, &dir, ["can0", "can1"], EmulatorSettings::default(), false)?;
    let stop_emulator = Arc::new(AtomicBool::new(false));
    let flag = stop_emulator.clone();
    let emu = std::thread::spawn(move || emulator.run_realtime(&flag, None));
    let mut station = PiperStation::new(
        EmulatedBus::open(&dir, "can0", Side::Host)?,
        EmulatedBus::open(&dir, "can1", Side::Host)?,
        DriverConfig::default(),
        DriverClock::Monotonic,
    );
    let result = (|| -> Result<Row> {
        station.startup(3_000_000_000).map_err(|e| anyhow!("startup: {e}"))?;
        let view = match kind {
            Setup::NoLiveView => None,
            _ => Some(live::LiveView::start(std::net::SocketAddr::from(([127, 0, 0, 1], 0)), 50.0, Some(arms))?),
        };
        let (stop_client, count) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicU64::new(0)));
        let reader = match (kind, view.as_ref()) {
            (Setup::Reading | Setup::Stalled, Some(v)) => {
                Some(client(v.port(), kind == Setup::Reading, stop_client.clone(), count.clone())?)
            }
            _ => None,
        };
        // Let the client subscribe before the loop starts.
        std::thread::sleep(Duration::from_millis(300));
        let settings = LoopConfig { rate_hz, ..LoopConfig::default() }.validate()?;
        let initial = station.read_state().map_err(|e| anyhow!("{e}"))?;
        let mut channels = Box::new(LoopChannels::new());
        let (ports, mut client_ports) = channels.split();
        let mut cl = ControlLoop::new(settings.clone(), ports, &initial);
        let mut pacer = WallClockPacer::new(settings.period_ns, 300_000.min(settings.period_ns / 2));
        let ticks = (seconds * rate_hz).round() as u64;
        let mut times = Vec::with_capacity(ticks as usize + 16);
        let peripherals = session::Peripherals {
            live: view.map(|v| session::live::LiveFeed::new(v, None, 2.0)),
            ..session::Peripherals::default()
        };
        let r = session::run_threaded(
            SessionParts { cl: &mut cl, client: &mut client_ports, robot: &mut station, pacer: &mut pacer },
            &WaypointScript::default(),
            peripherals,
            initial.position,
            Some(ticks),
            &AtomicBool::new(false),
            |_| {},
            |tick, _| {
                if let Some(t) = tick {
                    times.push((t.tick, t.time_ns));
                }
            },
            None,
        );
        stop_client.store(true, Ordering::Relaxed);
        if let Some(h) = reader {
            let _ = h.join();
        }
        // Start-to-start of consecutive ticks against the period (records the queue
        // dropped leave a gap that is not a tick's).
        let period = settings.period_ns as f64;
        let mut errors: Vec<f64> = times
            .windows(2)
            .filter(|w| w[1].0 == w[0].0 + 1)
            .map(|w| ((w[1].1 - w[0].1) as f64 - period).abs() * 1e-3)
            .collect();
        errors.sort_by(f64::total_cmp);
        Ok(Row {
            run: kind,
            ticks: r.ticks,
            late_ticks: r.late_ticks,
            period_error_p50_us: percentile(&errors, 0.5),
            period_error_p99_us: percentile(&errors, 0.99),
            period_error_max_us: errors.last().copied().unwrap_or(0.0),
            live: r.live,
            client_messages: (kind == Setup::Reading).then(|| count.load(Ordering::Relaxed)),
        })
    })();
    stop_emulator.store(true, Ordering::Relaxed);
    let _ = emu.join();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// Runs the four kinds at `rate_hz` for `seconds` each and prints the table, then one
/// JSON line.
pub fn run(rate_hz: f64, seconds: f64) -> Result<bool> {
    let kinds = [Setup::NoLiveView, Setup::NoClient, Setup::Reading, Setup::Stalled];
    let rows = kinds.iter().map(|k| one_run(*k, rate_hz, seconds)).collect::<Result<Vec<_>>>()?;
    let base = rows[0].period_error_p99_us.max(1e-3);
    let mut out = format!(
        "the loop at {rate_hz} Hz against the emulator, {seconds} s per run\n\n\
         | run | ticks | late | period error p50 / p99 / max, us | p99 / without | live queued / dropped / published | client got |\n\
         |---|---|---|---|---|---|---|\n"
    );
    for r in &rows {
        let live = r.live.as_ref().map_or("-".into(), |l| format!("{} / {} / {}", l.queued, l.dropped, l.published));
        out += &format!(
            "| {:?} | {} | {} | {:.1} / {:.1} / {:.1} | {:.2}x | {live} | {} |\n",
            r.run,
            r.ticks,
            r.late_ticks,
            r.period_error_p50_us,
            r.period_error_p99_us,
            r.period_error_max_us,
            r.period_error_p99_us / base,
            r.client_messages.map_or("-".into(), |n| n.to_string()),
        );
    }
    emit(&out);
    emit(&serde_json::to_string(&serde_json::json!({ "rate_hz": rate_hz, "seconds": seconds, "runs": rows }))?);
    Ok(true)
}
