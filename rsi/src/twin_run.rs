//! `embodirsi sim`: the control loop driving the twin in lockstep, as collection will run it.

use std::time::Instant;

use anyhow::{Context, Result};
use control::{
    ActionChunk, ControlInput, ControlLoop, JointVector, LockstepPacer, LoopChannels, LoopConfig, Pacer, Robot,
};
use record::lerobot::{DatasetSpec, DatasetWriter};
use record::mcap_log::McapLog;
use record::{CameraImage, DataSource, EpisodeMeta, RecordedFrame};
use serde::Serialize;
use sim_twin::render::{Camera, Frame, Renderer};
use sim_twin::{ArmKind, Scene, Station, Twin};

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
    /// Arm model.
    pub arm: ArmKind,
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

/// Runs the loop (500 Hz, lockstep) against the twin for `seconds` of simulated time.
pub fn run(scene: Scene, options: &SimRun<'_>, stop: &std::sync::atomic::AtomicBool) -> Result<SimRunReport> {
    let SimRun { arm, seed, seconds, motion, record, mcap, policy } = *options;
    let name = scene.spec.name.clone();
    let mut twin = Twin::new(scene, Station::new(arm)?, seed)?;
    let start_poses: Vec<_> = (0..twin.scene().spec.objects.len()).map(|i| twin.object_pose(i)).collect();
    let settings = LoopConfig::default().validate().context("loop configuration")?;
    let period = settings.period_ns;
    let mut channels = Box::new(LoopChannels::new());
    let (ports, mut client) = channels.split();
    twin.enable().map_err(|e| anyhow::anyhow!("{e}"))?;
    let initial = twin.read_state().map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut cl = ControlLoop::new(settings, ports, &initial);
    let mut pacer = LockstepPacer::new(period);
    let home = twin.station().home;
    let mut measured = initial.position;
    let mut external = match policy {
        Some(spec) => Some(
            policy_bridge::runner::connect(spec, None, std::time::Duration::from_secs(10))
                .with_context(|| format!("--policy {spec}"))?,
        ),
        None => None,
    };
    let observer = (Renderer::new(&twin), Camera::default_rig(224, 224));
    if motion == Motion::Sway || external.is_some() {
        let _ = client.inputs.enqueue(ControlInput::StartPolicy);
    }
    let ticks = (seconds * 1e9 / period as f64).ceil() as u64;
    let bar = indicatif::ProgressBar::new(ticks);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} ticks {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut limited = 0;
    let mut next_chunk_step = 0;
    // Recording runs between ticks: in lockstep the simulation waits for it.
    let task =
        twin.scene().spec.tasks.first().map_or_else(|| twin.scene().spec.title.clone(), |t| t.instruction.clone());
    let mut writer = match record {
        Some(opts) => {
            let cams = Camera::default_rig(opts.image_size, opts.image_size);
            let spec = dataset_spec(&cams, opts.video);
            Some((DatasetWriter::create(&opts.root, spec)?, Renderer::new(&twin), cams))
        }
        None => None,
    };
    // Frames stream to disk as they are rendered; the episode commits only when complete.
    let mut recorder = match writer.as_mut() {
        Some((w, renderer, cams)) => Some((w.begin_episode(&task)?, renderer, cams)),
        None => None,
    };
    let ticks_per_frame = (20_000_000 / period).max(1);
    let mut log = match mcap {
        Some(o) => Some((McapLog::create(&o.path)?, Renderer::new(&twin), Camera::default_rig(320, 240)[0])),
        None => None,
    };
    let t0 = Instant::now();
    let mut ran = 0;
    let mut episode_events = Vec::new();
    for k in 0..ticks {
        // SIGINT / SIGTERM: stop between ticks, finish the log cleanly.
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        ran += 1;
        let start = pacer.wait_next();
        let step = start.start_ns / 20_000_000;
        if let Some(transport) = external.as_mut() {
            // Lockstep: the simulation waits for the policy. A new chunk every 25 steps
            // (half a chunk), as openpi's ALOHA runtime re-plans.
            if step >= next_chunk_step {
                let obs = observation(&twin, &observer.0, &observer.1, &measured, &task, step, start.start_ns)?;
                let reply = transport.infer(&obs).with_context(|| format!("the policy at step {step}"))?;
                let _ = client.policy_chunks.enqueue(reply.to_chunk()?);
                next_chunk_step = step + 25;
            }
        } else if motion == Motion::Sway && step >= next_chunk_step {
            let _ = client.policy_chunks.enqueue(sway_chunk(&home, step));
            next_chunk_step = step + 25;
        }
        let record = cl.tick(&mut twin, &start);
        measured = record.state.position;
        if record.flags.contains(control::TickFlags::LIMITED) {
            limited += 1;
        }
        if let Some((episode, renderer, cams)) = recorder.as_mut()
            && k % ticks_per_frame == 0
        {
            episode.push(recorded_frame(&twin, renderer, cams.as_slice(), &record)?)?;
        }
        // The loop's queues feed the log, as a recorder thread would on the robot.
        while let Some(r) = client.records.dequeue() {
            if let Some((l, _, _)) = log.as_mut() {
                l.log_tick(&r)?;
            }
        }
        while let Some(e) = client.events.dequeue() {
            if let Some((l, _, _)) = log.as_mut() {
                l.log_event(&e)?;
            }
            episode_events.extend(record::EpisodeEvent::from_loop(&e, 0));
        }
        if let Some((l, renderer, cam)) = log.as_mut() {
            if k % ticks_per_frame == 0 {
                let objects: Vec<(String, [f64; 3], [f64; 4])> = (0..twin.scene().spec.objects.len())
                    .map(|i| {
                        let p = twin.object_pose(i);
                        let (t, q) = (p.translation.vector, p.rotation);
                        (twin.scene().spec.objects[i].name.clone(), [t.x, t.y, t.z], [q.i, q.j, q.k, q.w])
                    })
                    .collect();
                l.log_objects(start.start_ns, &objects)?;
            }
            if k % (5 * ticks_per_frame) == 0 {
                let mut frame = Frame::new(cam.width, cam.height);
                renderer.render(&twin, cam, &mut frame)?;
                let png = png_bytes(&frame)?;
                l.log_image(cam.name.as_str(), start.start_ns, "png", &png)?;
            }
        }
        if k % 500 == 0 {
            bar.set_position(k);
        }
    }
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let moved = start_poses
        .iter()
        .enumerate()
        .filter(|(i, p)| (twin.object_pose(*i).translation.vector - p.translation.vector).norm() > 0.01)
        .count();
    let interrupted = ran < ticks;
    let sim_seconds = ran as f64 * period as f64 * 1e-9;
    let mut frames_recorded = 0;
    // An interrupted episode is not written: the dataset keeps only complete episodes.
    if let Some((episode, _, _)) = recorder.filter(|_| !interrupted) {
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
            events: episode_events,
        };
        frames_recorded = episode.frames();
        episode.finish(&meta)?;
    }
    if let Some((w, _, _)) = writer.as_ref() {
        w.flush()?;
    }
    if let Some((l, _, _)) = log {
        l.finish()?;
    }
    Ok(SimRunReport {
        scene: name,
        seed,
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

fn png_bytes(frame: &Frame) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, frame.width as u32, frame.height as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(&frame.rgb)?;
    drop(w);
    Ok(out)
}

/// What the policy sees at 50 Hz step `step` (`now_ns` its stamp): the joint state
/// `state` and the cameras `cams` rendered now, with the instruction `task` (never object
/// poses).
pub(crate) fn observation(
    twin: &Twin,
    renderer: &Renderer,
    cams: &[Camera],
    state: &control::JointVector,
    task: &str,
    step: u64,
    now_ns: u64,
) -> Result<policy_bridge::Observation> {
    let mut images = Vec::with_capacity(cams.len());
    for c in cams {
        let mut frame = Frame::new(c.width, c.height);
        renderer.render(twin, c, &mut frame)?;
        images.push((
            c.name.as_str().to_string(),
            policy_bridge::Image { height: frame.height, width: frame.width, rgb: frame.rgb },
        ));
    }
    Ok(policy_bridge::Observation {
        state: state.0.map(|x| x as f32),
        images,
        prompt: task.to_string(),
        advantage: None,
        episode: 0,
        step,
        timestamp_ns: now_ns,
    })
}

/// The dataset of twin episodes: 50 Hz, ALOHA, the twin's cameras (PNG, or MP4 video).
pub fn dataset_spec(cameras: &[Camera], video: bool) -> DatasetSpec {
    DatasetSpec {
        fps: 50,
        robot_type: "aloha".into(),
        cameras: cameras.iter().map(|c| (c.name.as_str().to_string(), c.height, c.width)).collect(),
        video,
        advantage: false,
    }
}

/// One dataset frame: the tick's state and command, and the cameras rendered now.
pub fn recorded_frame(
    twin: &Twin,
    renderer: &Renderer,
    cams: &[Camera],
    r: &control::TickRecord,
) -> Result<RecordedFrame> {
    let to32 = |v: &control::JointVector| v.0.map(|x| x as f32);
    let mut images = Vec::with_capacity(cams.len());
    for c in cams {
        let mut frame = Frame::new(c.width, c.height);
        renderer.render(twin, c, &mut frame)?;
        images.push(CameraImage { width: frame.width, height: frame.height, rgb: frame.rgb });
    }
    Ok(RecordedFrame {
        state: to32(&r.state.position),
        velocity: to32(&r.state.velocity),
        effort: to32(&r.state.effort),
        action: to32(&r.command.position),
        source: r.source,
        intervention: r.flags.contains(control::TickFlags::INTERVENTION),
        recovery: r.flags.contains(control::TickFlags::RECOVERY),
        limited: r.flags.contains(control::TickFlags::LIMITED),
        advantage: None,
        images,
    })
}
