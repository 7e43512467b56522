//! `embodirsi sim` and `embodirsi render`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use super::{check_seconds, emit};

#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    pub(crate) scene: String,
    /// Seed of the reset draw.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Camera: cam_high, cam_left_wrist or cam_right_wrist.
    #[arg(long, default_value = "cam_high")]
    pub(crate) camera: String,
    /// Output PNG file.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Image width, px.
    #[arg(long, default_value_t = 640)]
    pub(crate) width: usize,
    /// Image height, px.
    #[arg(long, default_value_t = 480)]
    pub(crate) height: usize,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
}

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Scene: s1 (office), s2 (kitchen), s3 (household) or a scene TOML file.
    #[arg(long, default_value = "s1")]
    pub(crate) scene: String,
    /// Seed of the reset draw.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Simulated seconds to run.
    #[arg(long, default_value_t = 5.0)]
    pub(crate) seconds: f64,
    /// Arm model: piper or vx300s.
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// The station file of a lab's own layout (arm model, mounts, table, home pose,
    /// joint limits; `sim_twin::station::file` documents it), instead of the default
    /// Cobot Magic layout of --arm.
    #[arg(long, value_name = "FILE", conflicts_with = "arm")]
    pub(crate) station: Option<PathBuf>,
    /// An out-of-process policy drives the arms instead of --motion: `shm:NAME` (shared
    /// memory; e.g. `embodirsi-policy --shm NAME`) or `ws://HOST:PORT` (an openpi policy
    /// server). The simulation waits for each chunk, so runs stay deterministic.
    #[arg(long)]
    pub(crate) policy: Option<String>,
    /// What the arms do: hold the home pose, or sway under a scripted chunk policy.
    #[arg(long, value_enum, default_value = "sway")]
    pub(crate) motion: rsi::sim_run::Motion,
    /// Record the run (50 Hz, three cameras) as a LeRobot v3.0 dataset in this new folder.
    #[arg(long)]
    pub(crate) record: Option<PathBuf>,
    /// Side of the recorded camera images, px.
    #[arg(long, default_value_t = 224)]
    pub(crate) image_size: usize,
    /// With --record: store the cameras as MP4 video (AV1 through ffmpeg, as LeRobot
    /// does) instead of PNG images in the parquet files.
    #[arg(long, requires = "record")]
    pub(crate) video: bool,
    /// Also log the run to this MCAP file for Foxglove (joint states, events, object
    /// poses, cam_high at 10 Hz).
    #[arg(long)]
    pub(crate) mcap: Option<PathBuf>,
    /// Serve a live view for Foxglove (WebSocket: joint states, events, object poses,
    /// cam_high while watched, the status) and pace the run to real time; open Foxglove,
    /// Open connection, Foxglove WebSocket, the printed address.
    #[arg(long)]
    pub(crate) live: bool,
    /// The live view's address (loopback by default; a wider one on purpose only).
    #[arg(long, default_value = "127.0.0.1:8765", requires = "live")]
    pub(crate) live_bind: std::net::SocketAddr,
}

pub fn sim(args: &SimArgs) -> Result<bool> {
    check_seconds("--seconds", args.seconds)?;
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let station = super::station(args.station.as_deref(), &args.arm)?;
    if !(1..=4096).contains(&args.image_size) {
        bail!("--image-size: {} is invalid, expected 1..=4096 px", args.image_size);
    }
    let record = args.record.as_ref().map(|root| rsi::sim_run::RecordOptions {
        root: root.clone(),
        image_size: args.image_size,
        video: args.video,
    });
    let mcap = args.mcap.as_ref().map(|path| rsi::sim_run::McapOptions { path: path.clone() });
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone()).context("installing the signal handler")?;
    }
    let run = rsi::sim_run::SimRun {
        station: &station,
        seed: args.seed,
        seconds: args.seconds,
        motion: args.motion,
        record: record.as_ref(),
        mcap: mcap.as_ref(),
        live: args.live.then_some(args.live_bind),
        policy: args.policy.as_deref(),
    };
    let r = rsi::sim_run::run(scene, &run, &stop)?;
    emit(&format!(
        "scene {} seed {}: {:.2} s simulated in {:.2} s wall, real-time factor {:.1}\n\
         {} ticks at 500 Hz, {} limited, {} objects moved, state hash {:016x}",
        r.scene,
        r.seed,
        r.sim_seconds,
        r.wall_seconds,
        r.real_time_factor,
        r.ticks,
        r.limited_ticks,
        r.objects_moved,
        r.state_hash
    ));
    emit(&serde_json::to_string(&r)?);
    if r.interrupted {
        eprintln!(
            "interrupted after {:.2} s: logs finished cleanly, the unfinished episode not recorded",
            r.sim_seconds
        );
    }
    Ok(!r.interrupted)
}

pub fn render(args: &RenderArgs) -> Result<bool> {
    // Checked before the frame is allocated (a 100000 x 100000 frame is 30 GB).
    for (flag, side) in [("--width", args.width), ("--height", args.height)] {
        if !(1..=4096).contains(&side) {
            bail!("{flag}: {side} is invalid, expected 1..=4096 px");
        }
    }
    let scene = sim_twin::Scene::load(&args.scene).context("--scene")?;
    let arm = sim_twin::ArmKind::from_name(&args.arm).context("--arm")?;
    let name = sim_twin::render::CameraName::from_name(&args.camera).context("--camera")?;
    let twin = sim_twin::Twin::new(scene, sim_twin::Station::new(arm)?, args.seed)?;
    let rig = sim_twin::render::Camera::default_rig(args.width, args.height);
    let camera = rig.iter().find(|c| c.name == name).ok_or_else(|| anyhow::anyhow!("--camera: not in the rig"))?;
    let renderer = sim_twin::render::Renderer::new(&twin);
    let mut frame = sim_twin::render::Frame::new(args.width, args.height);
    renderer.render(&twin, camera, &mut frame).context("--width / --height")?;
    frame.write_png(&args.out)?;
    emit(&serde_json::to_string(&serde_json::json!({
        "scene": twin.scene().spec.name, "seed": args.seed, "camera": args.camera,
        "width": args.width, "height": args.height, "out": args.out,
    }))?);
    Ok(true)
}
