//! `embodirsi bench bridge`: round trip of one observation (state, three cameras,
//! prompt) to a 50 x 14 chunk with the echo policy, over iceoryx2 shared memory and over
//! the openpi websocket protocol, in the same run, at 224x224 and 480x640 images.
//!
//! Both servers run on threads of this process (the shared-memory path still goes
//! through iceoryx2's shared memory, the websocket path through loopback TCP), so the
//! figures are the transports' and codecs' cost, not process scheduling.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::openpi::{OpenpiClient, OpenpiServer};
use crate::protocol::CAMERAS;
use crate::shm::{ShmClient, ShmServer};
use crate::{EchoPolicy, Image, Observation, Policy};
use serde::Serialize;

/// A benchmark's result: its figures, or what stopped it.
pub type BenchResult<T> = Result<T, Box<dyn std::error::Error + Send + Sync>>;

/// Figures of one transport at one image size.
#[derive(Clone, Debug, Serialize)]
pub struct Latency {
    /// Median round trip, us.
    pub p50_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// Largest, us.
    pub max_us: f64,
}

/// One image size.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// Image height x width.
    pub image: String,
    /// Shared memory.
    pub shm: Latency,
    /// openpi websocket (images resized with padding to 224, as openpi's clients do).
    pub websocket: Latency,
    /// websocket p99 / shm p99.
    pub p99_ratio: f64,
}

/// The report.
#[derive(Clone, Debug, Serialize)]
pub struct BridgeBenchReport {
    /// Round trips per transport and size.
    pub round_trips: usize,
    /// Per image size.
    pub rows: Vec<Row>,
}

fn obs(step: u64, h: usize, w: usize) -> Observation {
    Observation {
        state: std::array::from_fn(|j| j as f32 * 0.1),
        images: CAMERAS
            .iter()
            .map(|c| (c.to_string(), Image { height: h, width: w, rgb: vec![(step % 251) as u8; h * w * 3] }))
            .collect(),
        prompt: "Put the pencil case in the metal box.".into(),
        advantage: None,
        episode: 0,
        step,
        timestamp_ns: 0,
    }
}

fn latency(mut samples: Vec<f64>) -> Latency {
    samples.sort_by(f64::total_cmp);
    let at = |p: f64| samples[((samples.len() - 1) as f64 * p).round() as usize];
    Latency { p50_us: at(0.5), p99_us: at(0.99), max_us: *samples.last().unwrap_or(&0.0) }
}

fn time(n: usize, h: usize, w: usize, mut f: impl FnMut(&Observation) -> BenchResult<()>) -> BenchResult<Latency> {
    let mut samples = Vec::with_capacity(n);
    for k in 0..n + n / 10 {
        let o = obs(k as u64, h, w);
        let t = Instant::now();
        f(&o)?;
        if k >= n / 10 {
            samples.push(t.elapsed().as_secs_f64() * 1e6); // after a warm-up tenth
        }
    }
    Ok(latency(samples))
}

/// Runs `round_trips` per transport and image size.
pub fn run(round_trips: usize) -> BenchResult<BridgeBenchReport> {
    let stop = Arc::new(AtomicBool::new(false));
    let name = format!("bench-{}", std::process::id());
    let shm_thread = {
        let (name, stop) = (name.clone(), stop.clone());
        std::thread::spawn(move || -> BenchResult<()> {
            let mut server = ShmServer::create(&name)?;
            server.serve(&mut EchoPolicy { horizon: 50 }, &stop)?;
            Ok(())
        })
    };
    let ws = OpenpiServer::bind("127.0.0.1:0", None)?;
    let addr = ws.local_addr();
    let ws_thread = {
        let stop = stop.clone();
        let policy: Arc<Mutex<dyn Policy>> = Arc::new(Mutex::new(EchoPolicy { horizon: 50 }));
        std::thread::spawn(move || ws.serve(policy, stop))
    };
    let result = (|| -> BenchResult<BridgeBenchReport> {
        let mut shm = ShmClient::connect(&name, Duration::from_secs(10))?;
        let mut wsc = OpenpiClient::connect(&format!("ws://{addr}"), None, Duration::from_secs(10))?;
        let mut rows = Vec::new();
        for (h, w) in [(224, 224), (480, 640)] {
            let s = time(round_trips, h, w, |o| {
                let r = shm.infer(o).map_err(|e| format!("shm at step {}: {e}", o.step))?;
                (r.actions.len() == 50).then_some(()).ok_or_else(|| format!("shm: {} actions", r.actions.len()).into())
            })?;
            let ws = time(round_trips, h, w, |o| {
                let r = wsc.infer(o).map_err(|e| format!("websocket at step {}: {e}", o.step))?;
                (r.actions.len() == 50).then_some(()).ok_or_else(|| format!("ws: {} actions", r.actions.len()).into())
            })?;
            rows.push(Row { image: format!("{h}x{w}"), p99_ratio: ws.p99_us / s.p99_us, shm: s, websocket: ws });
        }
        Ok(BridgeBenchReport { round_trips, rows })
    })();
    stop.store(true, Ordering::Relaxed);
    let _ = shm_thread.join();
    let _ = ws_thread.join();
    result
}

/// The readable table.
pub fn table(r: &BridgeBenchReport) -> String {
    let mut t = format!(
        "observation (14-d state, 3 cameras, prompt) -> 50 x 14 chunk, echo policy, {} round trips each\n\n\
         {:<10} {:>11} {:>11} {:>11} {:>11} {:>11} {:>11} {:>9}\n",
        r.round_trips, "images", "shm p50", "shm p99", "shm max", "ws p50", "ws p99", "ws max", "p99 x"
    );
    for row in &r.rows {
        t += &format!(
            "{:<10} {:>9.1}us {:>9.1}us {:>9.1}us {:>9.1}us {:>9.1}us {:>9.1}us {:>8.1}x\n",
            row.image,
            row.shm.p50_us,
            row.shm.p99_us,
            row.shm.max_us,
            row.websocket.p50_us,
            row.websocket.p99_us,
            row.websocket.max_us,
            row.p99_ratio
        );
    }
    if let Some(first) = r.rows.first() {
        t += &format!(
            "\nshared memory at 224x224: p99 {:.1} us (target <= 50 us), {:.1}x faster than the websocket path (target >= 30x)\n",
            first.shm.p99_us, first.p99_ratio
        );
    }
    t
}
