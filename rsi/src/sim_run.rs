//! `embodirsi sim`: the control loop driving the twin in lockstep, held, swaying under a
//! scripted policy or driven by an out-of-process one, optionally recorded as a LeRobot
//! dataset and logged to MCAP.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use control::{
    ActionChunk, ClientPorts, JointVector, LockstepSession, LoopChannels, LoopConfig, POLICY_STEP_NS, TickRecord,
};
use record::lerobot::{DatasetWriter, EpisodeWriter};
use record::mcap_log::McapLog;
use record::{DataSource, EpisodeEvent, EpisodeMeta};
use serde::Serialize;
use sim_twin::render::{Camera, Renderer};
use sim_twin::{Scene, Station, Twin};

use crate::cameras::{dataset_spec, observation, png_bytes, recorded_frame, render};

/// What the arms do during the run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// Hold the home pose.
    Hold,
    /// A scripted policy that sways both arms through 50-step chunks at 50 Hz.
    Sway,
}

/// Where and how to record the run as a LeRobot v3.0 dataset.
#[derive(Clone, Debug)]
pub struct RecordOptions {
    /// Dataset root (must not hold a dataset yet).
    pub root: std::path::PathBuf,
    /// Camera image side, px (square images).
    pub image_size: usize,
    /// MP4 video (needs ffmpeg) instead of PNG images.
    pub video: bool,
}

/// Also log the run to an MCAP file (Foxglove): joint states every tick, events, object
/// poses at 50 Hz, `cam_high` at 10 Hz.
#[derive(Clone, Debug)]
pub struct McapOptions {
    /// Output file.
    pub path: std::path::PathBuf,
}

/// What `embodirsi sim` runs.
#[derive(Clone, Copy, Debug)]
pub struct SimRun<'a> {
    /// The station: arm model, mounts, table, home pose, limits.
    pub station: &'a Station,
    /// Seed of the reset draw.
    pub seed: u64,
    /// Simulated seconds.
    pub seconds: f64,
    /// What the arms do.
    pub motion: Motion,
    /// Record a LeRobot dataset.
    pub record: Option<&'a RecordOptions>,
    /// Log to MCAP.
    pub mcap: Option<&'a McapOptions>,
    /// Serve a live view (Foxglove WebSocket) on this address, paced to real time.
    pub live: Option<std::net::SocketAddr>,
    /// An out-of-process policy (`shm:NAME` or `ws://HOST:PORT`) instead of `motion`.
    /// The simulation waits for each chunk (lockstep): the run is deterministic whatever
    /// the policy's latency.
    pub policy: Option<&'a str>,
}

/// Result of a run.
#[derive(Clone, Debug, Serialize)]
pub struct SimRunReport {
    /// Scene id.
    pub scene: String,
    /// Seed of the reset.
    pub seed: u64,
    /// Simulated seconds.
    pub sim_seconds: f64,
    /// Wall seconds.
    pub wall_seconds: f64,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
    /// Control ticks run.
    pub ticks: u64,
    /// True when a signal stopped the run early (the episode was then not recorded).
    pub interrupted: bool,
    /// Ticks on which the limiter changed the command.
    pub limited_ticks: u64,
    /// Objects that moved more than 1 cm.
    pub objects_moved: usize,
    /// Hash of the final state (same seed and inputs, same hash).
    pub state_hash: u64,
    /// Frames recorded (50 Hz), when recording.
    pub frames_recorded: usize,
}

/// Policy steps between two chunks of the scripted or external policy: half a chunk,
/// as openpi's ALOHA runtime re-plans.
const REPLAN_STEPS: u64 = 25;

fn sway_chunk(home: &JointVector, start_step: u64) -> ActionChunk {
    let mut targets = [*home; 50];
    for (i, t) in targets.iter_mut().enumerate() {
        let phase = (start_step + i as u64) as f64 * 0.02;
        for base in [0, 7] {
            t[base + 1] = home[base + 1] + 0.6 * (1.0 - (phase * 1.2).cos());
            t[base + 2] = home[base + 2] - 0.6 * (1.0 - (phase * 1.2).cos());
            t[base + 6] = 0.5 + 0.5 * (phase * 2.0).cos();
        }
    }
    ActionChunk::from_slice(start_step, &targets).unwrap_or_else(|_| unreachable!("50 targets fit a chunk"))
}

/// Who sends the policy port its chunks.
enum Driver {
    /// Nobody: the arms hold.
    Hold,
    /// The scripted sway.
    Sway { home: JointVector, next: u64 },
    /// An out-of-process policy, asked from the cameras between ticks.
    External {
        transport: Box<dyn policy_bridge::runner::PolicyTransport>,
        renderer: Renderer,
        cams: [Camera; 3],
        next: u64,
    },
}

impl Driver {
    fn new(options: &SimRun<'_>, twin: &Twin) -> Result<Driver> {
        if let Some(spec) = options.policy {
            let transport = policy_bridge::runner::connect(spec, None, std::time::Duration::from_secs(10))
                .with_context(|| format!("--policy {spec}"))?;
            let cams = Camera::default_rig(224, 224);
            return Ok(Driver::External { transport, renderer: Renderer::new(twin), cams, next: 0 });
        }
        Ok(match options.motion {
            Motion::Hold => Driver::Hold,
            Motion::Sway => Driver::Sway { home: twin.station().home, next: 0 },
        })
    }

    /// Sends the chunk due at `step`, if one is.
    fn before_tick(
        &mut self,
        twin: &Twin,
        client: &mut ClientPorts<'_>,
        measured: &JointVector,
        task: &str,
        step: u64,
    ) -> Result<()> {
        match self {
            Driver::Hold => {}
            Driver::Sway { home, next } if step >= *next => {
                let _ = client.policy_chunks.enqueue(sway_chunk(home, step));
                *next = step + REPLAN_STEPS;
            }
            Driver::External { transport, renderer, cams, next } if step >= *next => {
                // Lockstep: the simulation waits for the policy.
                let obs = observation(twin, renderer, cams, measured, task, step)?;
                let reply = transport.infer(&obs).with_context(|| format!("the policy at step {step}"))?;
                let _ = client.policy_chunks.enqueue(reply.to_chunk()?);
                *next = step + REPLAN_STEPS;
            }
            _ => {}
        }
        Ok(())
    }
}

/// The MCAP log of a run: ticks and events as they come, the station's URDF once, the
/// arms' links and the object poses at 50 Hz, `cam_high` at 10 Hz.
struct McapSink {
    log: McapLog,
    renderer: Renderer,
    cam: Camera,
}

impl McapSink {
    fn create(options: &McapOptions, twin: &Twin) -> Result<McapSink> {
        let cam = Camera::default_rig(320, 240)[0];
        let mut log = McapLog::create(&options.path)?;
        log.log_robot_description(0, &twin.station().robot_description())?;
        Ok(McapSink { log, renderer: Renderer::new(twin), cam })
    }

    /// The arms' links (at the measured `position`) and the object poses on the first tick
    /// of every policy step, the camera on every fifth step.
    fn after_tick(
        &mut self,
        twin: &Twin,
        position: &control::JointVector,
        tick: u64,
        ticks_per_step: u64,
        now_ns: u64,
    ) -> Result<()> {
        if tick.is_multiple_of(ticks_per_step) {
            let frames = twin.station().frame_transforms(position);
            let items = frames.iter().map(|f| (f.parent.as_str(), f.child.as_str(), f.translation, f.rotation));
            self.log.log_transforms(now_ns, items)?;
            self.log.log_objects(now_ns, &twin.named_object_poses())?;
        }
        if tick.is_multiple_of(5 * ticks_per_step) {
            let png = png_bytes(&render(twin, &self.renderer, &self.cam)?)?;
            self.log.log_image(self.cam.name.as_str(), now_ns, "png", &png)?;
        }
        Ok(())
    }
}

/// The live view of a run (`--live`): joint states, events, object poses at 50 Hz,
/// `cam_high` at about 17 Hz while a client watches it, the status at 2 Hz; the run is
/// paced to real time so that a person can follow it.
struct LiveSink {
    view: live::LiveView,
    renderer: Renderer,
    cam: Camera,
    started: Instant,
}

impl LiveSink {
    fn start(bind: std::net::SocketAddr, twin: &Twin) -> Result<LiveSink> {
        let view = live::LiveView::start(bind, 50.0, Some(twin.station().clone()))?;
        eprintln!("live view: ws://{}:{} (Foxglove: Open connection, Foxglove WebSocket)", bind.ip(), view.port());
        let cam = Camera::default_rig(320, 240)[0];
        Ok(LiveSink { view, renderer: Renderer::new(twin), cam, started: Instant::now() })
    }

    fn after_tick(&mut self, twin: &Twin, r: &TickRecord, k: u64, ticks_per_step: u64, elapsed_ns: u64) -> Result<()> {
        self.view.tick(r);
        if k.is_multiple_of(ticks_per_step) {
            self.view.objects(r.time_ns, twin.named_object_poses());
        }
        if k.is_multiple_of(3 * ticks_per_step) && self.view.wants_image(self.cam.name.as_str()) {
            let png = png_bytes(&render(twin, &self.renderer, &self.cam)?)?;
            self.view.image(self.cam.name.as_str(), r.time_ns, "png", &png);
        }
        if k.is_multiple_of(25 * ticks_per_step) {
            self.view.status(record::log_messages::SessionStatus {
                time_ns: r.time_ns,
                source: record::episode::source_name(r.source).into(),
                tick: r.tick,
                elapsed_s: elapsed_ns as f64 * 1e-9,
                // The twin's robot reports no fault bits; a loop fault stop shows in the flag.
                faults: if r.flags.contains(control::TickFlags::FAULT) { "fault" } else { "none" }.into(),
                records_dropped: r.records_dropped,
                ..Default::default()
            });
        }
        // Real time: the lockstep twin waits here when it is ahead of the wall clock.
        let ahead = Duration::from_nanos(elapsed_ns).saturating_sub(self.started.elapsed());
        if ahead > Duration::from_millis(2) {
            std::thread::sleep(ahead);
        }
        Ok(())
    }
}

/// The dataset episode being recorded, with the cameras it renders.
struct Recorder<'w> {
    episode: EpisodeWriter<'w>,
    renderer: Renderer,
    cams: [Camera; 3],
}

/// The loop's queues feed the log and the episode's events, as a recorder thread
/// would on the robot.
fn drain(
    client: &mut ClientPorts<'_>,
    log: Option<&mut McapSink>,
    live: Option<&LiveSink>,
    events: &mut Vec<EpisodeEvent>,
) -> Result<()> {
    let mut log = log;
    while let Some(r) = client.records.dequeue() {
        if let Some(l) = log.as_deref_mut() {
            l.log.log_tick(&r)?;
        }
    }
    while let Some(e) = client.events.dequeue() {
        if let Some(l) = log.as_deref_mut() {
            l.log.log_event(&e)?;
        }
        if let Some(l) = live {
            l.view.event(&e);
        }
        events.extend(EpisodeEvent::from_loop(&e, 0));
    }
    Ok(())
}

fn progress_bar(ticks: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(ticks);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} ticks {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// Runs the loop (500 Hz, lockstep) against the twin for `seconds` of simulated time;
/// `stop` (SIGINT, SIGTERM) ends it between ticks, with the logs finished cleanly.
pub fn run(scene: Scene, options: &SimRun<'_>, stop: &AtomicBool) -> Result<SimRunReport> {
    let name = scene.spec.name.clone();
    let mut twin = Twin::new(scene, options.station.clone(), options.seed)?;
    let start_poses: Vec<_> = (0..twin.scene().spec.objects.len()).map(|i| twin.object_pose(i)).collect();
    let settings = LoopConfig::default().validate().context("loop configuration")?;
    let period = settings.period_ns;
    let mut channels = Box::new(LoopChannels::new());
    let (mut session, initial) =
        LockstepSession::start(&mut twin, settings, &mut channels).map_err(|e| anyhow!("{e}"))?;
    let mut driver = Driver::new(options, &twin)?;
    if !matches!(driver, Driver::Hold) {
        session.start_policy();
    }
    let ticks = (options.seconds * 1e9 / period as f64).ceil() as u64;
    let bar = progress_bar(ticks);
    let task =
        twin.scene().spec.tasks.first().map_or_else(|| twin.scene().spec.title.clone(), |t| t.instruction.clone());
    // Recording runs between ticks: in lockstep the simulation waits for it. Frames
    // stream to disk as they are rendered; the episode commits only when complete.
    let mut writer = match options.record {
        Some(o) => {
            let spec = dataset_spec(&Camera::default_rig(o.image_size, o.image_size), o.video, twin.scene());
            Some((DatasetWriter::create(&o.root, spec)?, o.image_size))
        }
        None => None,
    };
    let mut recorder = match writer.as_mut() {
        Some((w, side)) => Some(Recorder {
            episode: w.begin_episode(&task)?,
            renderer: Renderer::new(&twin),
            cams: Camera::default_rig(*side, *side),
        }),
        None => None,
    };
    let mut log = options.mcap.map(|o| McapSink::create(o, &twin)).transpose()?;
    let mut live = options.live.map(|bind| LiveSink::start(bind, &twin)).transpose()?;
    let ticks_per_frame = session.ticks_per_step();
    let t0 = Instant::now();
    let (mut ran, mut limited) = (0, 0);
    let mut measured = initial.position;
    let mut episode_events = Vec::new();
    for k in 0..ticks {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        ran += 1;
        let now_ns = session.next_tick_ns();
        driver.before_tick(&twin, &mut session.client, &measured, &task, now_ns / POLICY_STEP_NS)?;
        let record: TickRecord = session.tick(&mut twin);
        measured = record.state.position;
        limited += u64::from(record.flags.contains(control::TickFlags::LIMITED));
        if let Some(r) = recorder.as_mut()
            && k % ticks_per_frame == 0
        {
            r.episode.push(recorded_frame(&twin, &r.renderer, &r.cams, &record)?)?;
        }
        drain(&mut session.client, log.as_mut(), live.as_ref(), &mut episode_events)?;
        if let Some(l) = log.as_mut() {
            l.after_tick(&twin, &measured, k, ticks_per_frame, now_ns)?;
        }
        if let Some(l) = live.as_mut() {
            l.after_tick(&twin, &record, k, ticks_per_frame, (k + 1) * period)?;
        }
        if k % 500 == 0 {
            bar.set_position(k);
        }
    }
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let interrupted = ran < ticks;
    let moved = start_poses
        .iter()
        .enumerate()
        .filter(|(i, p)| (twin.object_pose(*i).translation.vector - p.translation.vector).norm() > 0.01)
        .count();
    // An interrupted episode is not written: the dataset keeps only complete episodes.
    let frames_recorded = match recorder.filter(|_| !interrupted) {
        Some(r) => finish_episode(r.episode, &twin, options.seed, task, episode_events)?,
        None => 0,
    };
    if let Some((w, _)) = writer.as_ref() {
        w.flush()?;
    }
    if let Some(l) = log {
        l.log.finish()?;
    }
    let sim_seconds = ran as f64 * period as f64 * 1e-9;
    Ok(SimRunReport {
        scene: name,
        seed: options.seed,
        sim_seconds,
        wall_seconds: wall,
        real_time_factor: sim_seconds / wall,
        ticks: ran,
        interrupted,
        limited_ticks: limited,
        objects_moved: moved,
        state_hash: twin.state_hash(),
        frames_recorded,
    })
}

/// Commits the recorded episode; returns its frame count.
fn finish_episode(
    episode: EpisodeWriter<'_>,
    twin: &Twin,
    seed: u64,
    task: String,
    events: Vec<EpisodeEvent>,
) -> Result<usize> {
    let meta = EpisodeMeta {
        task,
        scene: twin.scene().spec.name.clone(),
        config_id: format!("seed-{seed}"),
        seed,
        round: 0,
        data_source: DataSource::Rollout,
        success: None,
        episode_id: format!("{}-{seed}-{:016x}", twin.scene().spec.name, twin.state_hash()),
        reset: twin.reset_sample().offsets(),
        events,
    };
    let frames = episode.frames();
    episode.finish(&meta)?;
    Ok(frames)
}
