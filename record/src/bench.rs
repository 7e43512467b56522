//! `embodirsi bench record`: the LeRobot writer fed at 50 Hz with three 480x640 cameras
//! from a synthetic source, as the control loop's recorder feeds it on the robot.
//!
//! Three threads, as in a recording run: the *source* produces a frame every 20 ms
//! (paced by absolute deadlines) and hands it over a bounded queue with `try_send`, so a
//! writer that falls behind shows up as dropped frames, never as a late source; the
//! *writer* streams frames into episodes; the writer's *PNG encoder* threads compress the
//! images. CPU time comes from `getrusage` per thread (writer) and per process.
//!
//! Images look like camera images, not like test patterns: a shaded table, moving
//! coloured objects and +-1 LSB of sensor noise on every pixel, so PNG cannot shrink
//! them to nothing.

use control::cpu_time::cpu_seconds;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::lerobot::{DatasetSpec, DatasetWriter};
use crate::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};
use control::Source;
use serde::Serialize;

/// A benchmark's result: its figures, or what stopped it.
pub type BenchResult<T> = Result<T, Box<dyn std::error::Error + Send + Sync>>;

/// What to run.
#[derive(Clone, Debug)]
pub struct RecordBenchOptions {
    /// Seconds of recording.
    pub seconds: f64,
    /// Frames per second.
    pub fps: u32,
    /// Image height, px.
    pub height: usize,
    /// Image width, px.
    pub width: usize,
    /// Seconds per episode (episodes are committed as they end).
    pub episode_seconds: f64,
    /// Dataset directory (created; must not hold a dataset).
    pub out: PathBuf,
    /// MP4 video through ffmpeg instead of PNG images.
    pub video: bool,
}

/// Figures of one run.
#[derive(Clone, Debug, Serialize)]
pub struct RecordBenchReport {
    /// Seconds of recording asked for.
    pub seconds: f64,
    /// Frames per second.
    pub fps: u32,
    /// Cameras per frame.
    pub cameras: usize,
    /// Image height, px.
    pub height: usize,
    /// Image width, px.
    pub width: usize,
    /// Frames the source produced.
    pub frames_offered: u64,
    /// Frames committed to the dataset.
    pub frames_written: u64,
    /// Frames the source could not hand over (the writer's queue was full).
    pub frames_dropped: u64,
    /// Episodes committed.
    pub episodes: u64,
    /// Writer thread CPU time over wall time (1.0 = one core busy).
    pub writer_cpu_share: f64,
    /// Whole process (source, writer, encoders) CPU time over wall time, in cores.
    pub process_cpu_cores: f64,
    /// Encoder threads.
    pub encoder_threads: usize,
    /// Raw image data offered, MB/s.
    pub raw_mb_per_s: f64,
    /// Dataset size on disk, MB.
    pub mb_written: f64,
    /// Dataset size over wall time, MB/s.
    pub mb_per_s: f64,
    /// Wall time from the first frame to the last commit, s.
    pub wall_s: f64,
}

/// A camera-like image: frame `k` of camera `cam`.
fn synthetic_image(cam: usize, k: usize, height: usize, width: usize, noise: &mut u64) -> CameraImage {
    let mut rgb = vec![0u8; 3 * width * height];
    let objects = [(0.3, 0.5, [200u8, 40, 40]), (0.6, 0.4, [40, 160, 60]), (0.45, 0.7, [230, 200, 40])];
    for y in 0..height {
        for x in 0..width {
            let (u, v) = (x as f64 / width as f64, y as f64 / height as f64);
            // Table: a warm gradient, lit from the top-left, different per camera.
            let shade = 0.55 + 0.35 * (1.0 - 0.5 * u - 0.5 * v) + 0.05 * cam as f64;
            let mut c = [(170.0 * shade) as u8, (140.0 * shade) as u8, (110.0 * shade) as u8];
            for (i, (ox, oy, col)) in objects.iter().enumerate() {
                let phase = (k as f64 * 0.04 + i as f64) * std::f64::consts::TAU / 3.0;
                let (cx, cy) = (ox + 0.08 * phase.cos(), oy + 0.05 * phase.sin());
                if (u - cx).abs() < 0.06 && (v - cy).abs() < 0.08 {
                    c = *col;
                }
            }
            let p = 3 * (y * width + x);
            for ch in 0..3 {
                // xorshift64: +-1 LSB of sensor noise.
                *noise ^= *noise << 13;
                *noise ^= *noise >> 7;
                *noise ^= *noise << 17;
                rgb[p + ch] = c[ch].saturating_add_signed((*noise % 3) as i8 - 1);
            }
        }
    }
    CameraImage::from_rgb(width, height, rgb)
}

fn dir_bytes(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => dir_bytes(&e.path()),
            _ => e.metadata().map_or(0, |m| m.len()),
        })
        .sum()
}

/// Runs the benchmark; the dataset stays at `options.out`.
pub fn run(options: &RecordBenchOptions) -> BenchResult<RecordBenchReport> {
    let RecordBenchOptions { seconds, fps, height, width, episode_seconds, ref out, .. } = *options;
    const CAMERAS: [&str; 3] = ["cam_high", "cam_left_wrist", "cam_right_wrist"];
    let spec = DatasetSpec {
        fps,
        robot_type: "aloha".into(),
        cameras: CAMERAS.iter().map(|c| (c.to_string(), height, width)).collect(),
        video: options.video,
        advantage: false,
        camera_timing: false,
        privileged_objects: Vec::new(),
    };
    let mut writer = DatasetWriter::create(out, spec).map_err(|e| format!("creating {}: {e}", out.display()))?;
    let encoder_threads = writer.encoder_threads();
    // One second of distinct images per camera, made before the clock starts.
    let mut noise = 0x9E37_79B9_7F4A_7C15u64;
    let bank: Vec<Vec<CameraImage>> = (0..fps as usize)
        .map(|k| (0..CAMERAS.len()).map(|c| synthetic_image(c, k, height, width, &mut noise)).collect())
        .collect();
    let total = (seconds * fps as f64).round() as u64;
    let per_episode = ((episode_seconds * fps as f64).round() as u64).max(1);
    // Half a second of frames may wait for the writer.
    let (tx, rx) = crossbeam_channel::bounded::<RecordedFrame>(fps as usize / 2 + 1);
    let dropped = AtomicU64::new(0);
    let cpu0 = cpu_seconds(libc::RUSAGE_SELF);
    let t0 = Instant::now();
    let (episodes, written, writer_cpu) = std::thread::scope(|s| -> BenchResult<(u64, u64, f64)> {
        let bank = &bank;
        let dropped = &dropped;
        s.spawn(move || {
            let period = Duration::from_secs_f64(1.0 / fps as f64);
            for k in 0..total {
                let deadline = t0 + period * k as u32;
                if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
                let t = k as f32 / fps as f32;
                let q = std::array::from_fn(|j| 0.3 * (t + j as f32 * 0.2).sin());
                let frame = RecordedFrame {
                    state: q,
                    velocity: std::array::from_fn(|j| 0.3 * (t + j as f32 * 0.2).cos()),
                    effort: [0.0; 14],
                    action: q,
                    source: Source::Policy,
                    intervention: false,
                    recovery: false,
                    limited: false,
                    advantage: None,
                    images: bank[k as usize % bank.len()].clone(),
                    privileged_object_poses: Vec::new(),
                };
                if tx.try_send(frame).is_err() {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        });
        let writer_thread = s.spawn(move || -> BenchResult<(u64, u64, f64)> {
            let (mut episodes, mut written) = (0u64, 0u64);
            let task = "Put the pencil case in the metal box.";
            let mut frames = rx.iter().peekable();
            while frames.peek().is_some() {
                let mut ep = writer.begin_episode(task)?;
                for f in frames.by_ref().take(per_episode as usize) {
                    ep.push(f)?;
                }
                written += ep.frames() as u64;
                let meta = EpisodeMeta {
                    task: task.into(),
                    scene: "synthetic".into(),
                    config_id: "bench".into(),
                    seed: 0,
                    round: 0,
                    data_source: DataSource::Hil,
                    success: None,
                    episode_id: format!("bench-{episodes}"),
                    reset: Default::default(),
                    events: Vec::new(),
                };
                ep.finish(&meta)?;
                episodes += 1;
            }
            // The last commit is part of the run: wait for it, and report its errors.
            writer.flush()?;
            Ok((episodes, written, cpu_seconds(libc::RUSAGE_THREAD)))
        });
        writer_thread.join().map_err(|_| "the writer thread panicked")?
    })?;
    let wall = t0.elapsed().as_secs_f64();
    let process_cpu = cpu_seconds(libc::RUSAGE_SELF) - cpu0;
    let bytes = dir_bytes(out);
    let image_bytes = (CAMERAS.len() * 3 * height * width) as f64;
    Ok(RecordBenchReport {
        seconds,
        fps,
        cameras: CAMERAS.len(),
        height,
        width,
        frames_offered: total,
        frames_written: written,
        frames_dropped: dropped.load(Ordering::Relaxed),
        episodes,
        writer_cpu_share: writer_cpu / wall,
        process_cpu_cores: process_cpu / wall,
        encoder_threads,
        raw_mb_per_s: image_bytes * fps as f64 / 1e6,
        mb_written: bytes as f64 / 1e6,
        mb_per_s: bytes as f64 / 1e6 / wall,
        wall_s: wall,
    })
}

/// The readable table.
pub fn table(r: &RecordBenchReport) -> String {
    format!(
        "LeRobot writer: {} Hz x {} cameras at {}x{} ({:.0} MB/s raw) for {:.1} s, {} encoder threads\n\n\
         {:<34}{:>12}\n{:<34}{:>12}\n{:<34}{:>12}\n{:<34}{:>12}\n{:<34}{:>11.1}%\n{:<34}{:>12.2}\n\
         {:<34}{:>12.1}\n{:<34}{:>12.1}\n\n\
         dropped frames: {} (target 0); writer thread: {:.1} % of one core (target < 25 %)\n",
        r.fps,
        r.cameras,
        r.height,
        r.width,
        r.raw_mb_per_s,
        r.seconds,
        r.encoder_threads,
        "frames offered",
        r.frames_offered,
        "frames written",
        r.frames_written,
        "frames dropped",
        r.frames_dropped,
        "episodes committed",
        r.episodes,
        "writer thread CPU (one core)",
        100.0 * r.writer_cpu_share,
        "process CPU (cores, with encoders)",
        r.process_cpu_cores,
        "MB written",
        r.mb_written,
        "MB/s written",
        r.mb_per_s,
        r.frames_dropped,
        100.0 * r.writer_cpu_share,
    )
}
