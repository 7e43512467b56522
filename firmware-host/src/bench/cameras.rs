//! `firmware-host bench cameras`: the robot process's camera path under the load it has
//! in a HIL or evaluation session, measured in one run.
//!
//! Each camera is an MJPEG source in its own `gst-launch-1.0` process (`videotestsrc`
//! encoded to JPEG, streamed over loopback TCP as an IP camera streams, so its encoding
//! costs this process nothing, as a UVC camera's encoder costs the host nothing). This
//! process captures them through GStreamer into the slots, and at 50 Hz, as the session
//! worker does, records every camera's frame into a LeRobot dataset and sends an
//! observation with every camera decoded and resized to the policy's size over shared
//! memory to an echo policy (`embodirsi-policy`, in its own process).
//!
//! Figures: per camera, the age of the frame each observation used at its request
//! (capture to policy request) against the source's own frame interval and its
//! jitter, frames dropped (intervals longer than 1.5 nominal ones), and the CPU the
//! cameras cost: the process's CPU with cameras less the same 50 Hz work without them
//! (the baseline, measured first in the same run), per camera.

use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use cameras::Rig;
use control::cpu_time::cpu_seconds;
use firmware_host::vision::RobotCameras;
use policy_bridge::runner::PolicyTransport;
use record::lerobot::{DatasetSpec, DatasetWriter};
use record::{DataSource, EpisodeMeta, RecordedFrame};
use serde::Serialize;

use super::percentile;
use crate::emit;

/// `firmware-host bench cameras` settings.
#[derive(clap::Args, Debug, Clone)]
pub struct CameraBenchArgs {
    /// Seconds measured with cameras (the baseline without them runs a quarter as long).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Cameras (the ALOHA rig has 3).
    #[arg(long, default_value_t = 3)]
    pub cameras: usize,
    /// Frame width, px.
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Frame height, px.
    #[arg(long, default_value_t = 480)]
    pub height: usize,
    /// Frames per second of each source.
    #[arg(long, default_value_t = 30)]
    pub fps: u32,
    /// Side of the square images sent to the policy, px.
    #[arg(long, default_value_t = 224)]
    pub policy_image_size: usize,
    /// An observation every this many 50 Hz steps (1: every step, the most a policy asks).
    #[arg(long, default_value_t = 1)]
    pub observe_every: u64,
}

/// Kills the source processes however the bench ends.
struct Sources(Vec<Child>);

impl Drop for Sources {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[derive(Serialize)]
struct CameraRow {
    name: String,
    frames: u64,
    /// Frames the source sent that never arrived: the frames its first-to-last arrival
    /// span holds at the nominal rate, less those that arrived.
    dropped: u64,
    /// Intervals longer than 1.5 nominal ones (a late frame; the next comes early).
    late: u64,
    interval_p50_ms: f64,
    interval_p99_ms: f64,
    /// p99 of |interval - nominal|.
    jitter_p99_ms: f64,
    age_at_request_p50_ms: f64,
    age_at_request_p99_ms: f64,
    /// age p99 less (one nominal interval + the source's jitter p99): what the capture
    /// path adds; the target is at most 5 ms.
    added_p99_ms: f64,
}

#[derive(Serialize)]
struct Report {
    cameras: usize,
    width: usize,
    height: usize,
    fps: u32,
    policy_image_size: usize,
    seconds: f64,
    observations: u64,
    recorded_frames: u64,
    build_observation_p50_ms: f64,
    build_observation_p99_ms: f64,
    baseline_cpu_percent_of_core: f64,
    with_cameras_cpu_percent_of_core: f64,
    cameras_cpu_percent_of_core_each: f64,
    per_camera: Vec<CameraRow>,
}

fn free_port() -> Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// Starts one MJPEG source process per camera; returns them and their ports once each
/// accepts connections.
fn start_sources(args: &CameraBenchArgs) -> Result<(Sources, Vec<u16>)> {
    let mut sources = Sources(Vec::new());
    let mut ports = Vec::new();
    for _ in 0..args.cameras {
        let port = free_port()?;
        let pipeline = format!(
            "videotestsrc is-live=true pattern=ball ! video/x-raw,width={},height={},framerate={}/1 ! \
             jpegenc quality=85 ! multipartmux ! tcpserversink host=127.0.0.1 port={port} sync-method=latest-keyframe",
            args.width, args.height, args.fps
        );
        let child = Command::new("gst-launch-1.0")
            .arg("-q")
            .args(pipeline.split_whitespace())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("starting gst-launch-1.0 (Debian: gstreamer1.0-tools)")?;
        sources.0.push(child);
        ports.push(port);
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    for &port in &ports {
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            if Instant::now() > deadline {
                bail!("the MJPEG source on port {port} did not start");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    Ok((sources, ports))
}

fn rig(args: &CameraBenchArgs, ports: &[u16]) -> Result<Rig> {
    let mut text = String::new();
    for (i, port) in ports.iter().enumerate() {
        text += &format!(
            "[[camera]]\nname = \"cam_{i}\"\nwidth = {w}\nheight = {h}\nfps = {fps}\n\
             pipeline = \"tcpclientsrc host=127.0.0.1 port={port} ! multipartdemux\"\nformat = \"jpeg\"\n\
             stale_after_ms = 500\nfov_y_deg = 60\nmount = {{ world = {{ eye = [0.0, 0.0, 0.6], look_at = [0.4, 0.0, 0.0] }} }}\n\n",
            w = args.width,
            h = args.height,
            fps = args.fps
        );
    }
    Ok(Rig::parse(&text, "<bench rig>", std::path::Path::new("."))?)
}

/// An echo policy on shared memory in its own process (`embodirsi-policy`, built beside
/// this binary), so that its server's polling is not counted as this process's CPU.
fn echo_policy(name: &str) -> Result<(Box<dyn PolicyTransport>, Sources)> {
    let exe = std::env::current_exe()?;
    let server = exe.with_file_name("embodirsi-policy");
    let child = Command::new(&server)
        .args(["--shm", name])
        .stdout(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {} (`cargo build --bins` builds it)", server.display()))?;
    // Killed if the connection fails, as at the end of the bench.
    let server = Sources(vec![child]);
    let client = policy_bridge::runner::connect(&format!("shm:{name}"), None, Duration::from_secs(10))?;
    Ok((client, server))
}

/// What one 50 Hz phase measured.
#[derive(Default)]
struct Phase {
    cpu_percent: f64,
    observations: u64,
    recorded: u64,
    build_ms: Vec<f64>,
    ages_ms: Vec<Vec<f64>>,
}

/// `seconds` of the session worker's camera work at 50 Hz: a dataset frame every step
/// and an observation every `observe_every` steps (state only without `cams`).
fn phase(
    seconds: f64,
    args: &CameraBenchArgs,
    mut cams: Option<&mut RobotCameras>,
    writer: &mut DatasetWriter,
    policy: &mut dyn PolicyTransport,
) -> Result<Phase> {
    let mut out = Phase { ages_ms: vec![Vec::new(); args.cameras], ..Phase::default() };
    let mut episode = writer.begin_episode("bench")?;
    let steps = (seconds * 50.0).round() as u64;
    let (cpu0, t0) = (cpu_seconds(libc::RUSAGE_SELF), Instant::now());
    for step in 0..steps {
        let due = t0 + Duration::from_millis(20 * step);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let now = cameras::monotonic_ns();
        let images = match cams.as_deref_mut() {
            Some(c) => c.dataset_images(now).map_err(|f| anyhow!("{f}"))?.0,
            None => Vec::new(),
        };
        episode.push(RecordedFrame {
            state: [0.0; 14],
            velocity: [0.0; 14],
            effort: [0.0; 14],
            action: [0.0; 14],
            source: control::Source::Policy,
            intervention: false,
            recovery: false,
            limited: false,
            advantage: None,
            images,
            privileged_object_poses: Vec::new(),
        })?;
        out.recorded += 1;
        if step % args.observe_every != 0 {
            continue;
        }
        let t_build = Instant::now();
        let request_ns = cameras::monotonic_ns();
        let images = match cams.as_deref_mut() {
            Some(c) => {
                let (images, used) = c.policy_images(request_ns).map_err(|e| anyhow!("{e}"))?;
                for (ages, u) in out.ages_ms.iter_mut().zip(used) {
                    ages.push(u.age_ms);
                }
                images
            }
            None => Vec::new(),
        };
        let obs = policy_bridge::Observation {
            state: [0.0; 14],
            images,
            prompt: "bench".into(),
            advantage: None,
            episode: 0,
            step,
            timestamp_ns: request_ns,
        };
        out.build_ms.push(t_build.elapsed().as_secs_f64() * 1e3);
        policy.infer(&obs)?;
        out.observations += 1;
    }
    let wall = t0.elapsed().as_secs_f64();
    out.cpu_percent = 100.0 * (cpu_seconds(libc::RUSAGE_SELF) - cpu0) / wall;
    let meta = EpisodeMeta {
        task: "bench".into(),
        scene: "bench".into(),
        config_id: String::new(),
        seed: 0,
        round: 0,
        data_source: DataSource::Hil,
        success: None,
        episode_id: format!("bench-{}", cams.is_some()),
        reset: Default::default(),
        events: Vec::new(),
    };
    episode.finish(&meta)?;
    Ok(out)
}

/// Every frame's capture time per camera, polled at 1 kHz on its own thread (each frame
/// carries its own stamp, so the polling rate only bounds what it could miss).
fn watch_arrivals(cams: &RobotCameras, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<Vec<Vec<u64>>> {
    let mut follower = cams.follower();
    let n = cams.rig().cameras.len();
    std::thread::spawn(move || {
        let mut arrivals = vec![Vec::new(); n];
        while !stop.load(Ordering::Relaxed) {
            for (name, f) in follower.new_frames() {
                let i = name.trim_start_matches("cam_").parse::<usize>().unwrap_or(0).min(n - 1);
                arrivals[i].push(f.capture_ns);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        arrivals
    })
}

fn camera_row(name: String, arrivals: &[u64], ages: &mut [f64], fps: u32) -> CameraRow {
    let nominal = 1e3 / fps as f64;
    let mut intervals: Vec<f64> = arrivals.windows(2).map(|w| (w[1] - w[0]) as f64 * 1e-6).collect();
    let late = intervals.iter().filter(|i| **i > 1.5 * nominal).count() as u64;
    let span_ms = match (arrivals.first(), arrivals.last()) {
        (Some(a), Some(b)) => (b - a) as f64 * 1e-6,
        _ => 0.0,
    };
    let expected = (span_ms / nominal).round() as u64 + u64::from(!arrivals.is_empty());
    let dropped = expected.saturating_sub(arrivals.len() as u64);
    let mut jitter: Vec<f64> = intervals.iter().map(|i| (i - nominal).abs()).collect();
    intervals.sort_by(f64::total_cmp);
    jitter.sort_by(f64::total_cmp);
    ages.sort_by(f64::total_cmp);
    let (age_p99, jitter_p99) = (percentile(ages, 0.99), percentile(&jitter, 0.99));
    CameraRow {
        name,
        frames: arrivals.len() as u64,
        dropped,
        late,
        interval_p50_ms: percentile(&intervals, 0.5),
        interval_p99_ms: percentile(&intervals, 0.99),
        jitter_p99_ms: jitter_p99,
        age_at_request_p50_ms: percentile(ages, 0.5),
        age_at_request_p99_ms: age_p99,
        added_p99_ms: age_p99 - nominal - jitter_p99,
    }
}

/// Runs the bench and prints its table and JSON line.
pub fn run(args: &CameraBenchArgs) -> Result<bool> {
    if !(args.seconds > 0.0 && args.seconds <= 3600.0) {
        bail!("--seconds must be in (0, 3600]");
    }
    if !(1..=8).contains(&args.cameras) || args.observe_every == 0 {
        bail!("--cameras must be 1..=8 and --observe-every at least 1");
    }
    let (_sources, ports) = start_sources(args)?;
    let rig = rig(args, &ports)?;
    let out_dir: PathBuf = std::env::temp_dir().join(format!("fh-bench-cameras-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    let (mut policy, _server) = echo_policy(&format!("fh-bench-cam-{}", std::process::id()))?;
    let spec = |cameras| DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras,
        video: false,
        advantage: false,
        camera_timing: false,
        privileged_objects: Vec::new(),
    };

    eprintln!("baseline: the 50 Hz recording and policy requests without cameras ...");
    let mut writer = DatasetWriter::create(&out_dir.join("baseline"), spec(Vec::new()))?;
    let baseline = phase((args.seconds / 4.0).max(1.0), args, None, &mut writer, policy.as_mut())?;
    drop(writer);

    eprintln!(
        "with {} cameras at {}x{} {} Hz for {} s ...",
        args.cameras, args.width, args.height, args.fps, args.seconds
    );
    let mut cams = RobotCameras::open(rig, args.policy_image_size, Duration::from_secs(10), None, false)?;
    std::thread::sleep(Duration::from_millis(500));
    let stop_watch = Arc::new(AtomicBool::new(false));
    let watcher = watch_arrivals(&cams, stop_watch.clone());
    let mut writer = DatasetWriter::create(&out_dir.join("cameras"), spec(cams.dataset_cameras()))?;
    let mut measured = phase(args.seconds, args, Some(&mut cams), &mut writer, policy.as_mut())?;
    drop(writer);
    stop_watch.store(true, Ordering::Relaxed);
    let arrivals = watcher.join().map_err(|_| anyhow!("the arrival watcher panicked"))?;
    drop(policy);
    let _ = std::fs::remove_dir_all(&out_dir);

    let per_camera: Vec<CameraRow> = (0..args.cameras)
        .map(|i| camera_row(format!("cam_{i}"), &arrivals[i], &mut measured.ages_ms[i], args.fps))
        .collect();
    measured.build_ms.sort_by(f64::total_cmp);
    let report = Report {
        cameras: args.cameras,
        width: args.width,
        height: args.height,
        fps: args.fps,
        policy_image_size: args.policy_image_size,
        seconds: args.seconds,
        observations: measured.observations,
        recorded_frames: measured.recorded,
        build_observation_p50_ms: percentile(&measured.build_ms, 0.5),
        build_observation_p99_ms: percentile(&measured.build_ms, 0.99),
        baseline_cpu_percent_of_core: baseline.cpu_percent,
        with_cameras_cpu_percent_of_core: measured.cpu_percent,
        cameras_cpu_percent_of_core_each: (measured.cpu_percent - baseline.cpu_percent) / args.cameras as f64,
        per_camera,
    };
    print_table(&report);
    emit(&serde_json::to_string(&report)?);
    Ok(true)
}

fn print_table(r: &Report) {
    eprintln!(
        "{} cameras {}x{} @ {} Hz, observations every {} ms at {} px, {} s",
        r.cameras,
        r.width,
        r.height,
        r.fps,
        20 * (r.recorded_frames / r.observations.max(1)),
        r.policy_image_size,
        r.seconds
    );
    eprintln!(
        "camera   frames dropped late  interval p50/p99 ms  jitter p99 ms  age at request p50/p99 ms  added p99 ms"
    );
    for c in &r.per_camera {
        eprintln!(
            "{:<8} {:>6} {:>7} {:>4}  {:>8.1} / {:<8.1}  {:>13.2}  {:>11.1} / {:<11.1}  {:>12.2}",
            c.name,
            c.frames,
            c.dropped,
            c.late,
            c.interval_p50_ms,
            c.interval_p99_ms,
            c.jitter_p99_ms,
            c.age_at_request_p50_ms,
            c.age_at_request_p99_ms,
            c.added_p99_ms
        );
    }
    eprintln!(
        "observation build (decode + resize, all cameras): p50 {:.2} ms, p99 {:.2} ms",
        r.build_observation_p50_ms, r.build_observation_p99_ms
    );
    eprintln!(
        "CPU, % of one core: baseline {:.1}, with cameras {:.1}: {:.1} per camera ({:.2}x the baseline in all)",
        r.baseline_cpu_percent_of_core,
        r.with_cameras_cpu_percent_of_core,
        r.cameras_cpu_percent_of_core_each,
        r.with_cameras_cpu_percent_of_core / r.baseline_cpu_percent_of_core.max(1e-9)
    );
}
