//! `firmware-host run | emulate | inject`.

use std::path::Path;
use std::sync::atomic::Ordering;

use anyhow::{Context, Result, anyhow};
use control::rt_setup::{self, RtConfig};
use control::{ControlLoop, LoopChannels, Robot, WallClockPacer};
use std::path::PathBuf;

use firmware_host::campaign::Campaign;
use firmware_host::campaign::plan::{Kind, LoadedPlan};
use firmware_host::campaign::state::{CampaignState, SessionEntry};
use firmware_host::can::CanBus;
use firmware_host::can::emulated::{EmulatedBus, Side as BusSide};
use firmware_host::can::socketcan_bus::SocketCanBus;
use firmware_host::config::{EmulateConfig, Handover, RunConfig, Transport};
use firmware_host::driver::{DriveGuard, DriverClock, DriverEvent, PiperStation};
use firmware_host::emulator::Emulator;
use firmware_host::operator::EvaluationLog;
use firmware_host::session::{self, SessionParts};

use crate::{emit, stop_flag};

fn open_socketcan(name: &str) -> Result<SocketCanBus> {
    SocketCanBus::open(name).map_err(|e| {
        anyhow!(
            "{e}; is the CAN adapter plugged in and the interface up? (`ip link show {name}`; bring it up with \
             `sudo ip link set {name} up type can bitrate 1000000 restart-ms 100`)"
        )
    })
}

/// `firmware-host run --config F`.
pub fn run(path: &Path) -> Result<bool> {
    let config = RunConfig::load(path)?;
    run_config(&config, None)
}

/// A campaign to run in the session: its plan, its state (new or resumed), its folder.
struct CampaignParts {
    plan: LoadedPlan,
    state: CampaignState,
    out: PathBuf,
}

/// Opens the buses of `config` and runs it (with a campaign, if given).
fn run_config(config: &RunConfig, campaign: Option<CampaignParts>) -> Result<bool> {
    match config.bus.transport {
        Transport::Socketcan => {
            let (l, r) = (open_socketcan(&config.bus.left)?, open_socketcan(&config.bus.right)?);
            run_on(PiperStation::new(l, r, config.driver.clone(), DriverClock::Monotonic), config, campaign)
        }
        Transport::Emulated => {
            let dir = &config.bus.emulated_dir;
            let l = EmulatedBus::open(dir, &config.bus.left, BusSide::Host)?;
            let r = EmulatedBus::open(dir, &config.bus.right, BusSide::Host)?;
            run_on(PiperStation::new(l, r, config.driver.clone(), DriverClock::Monotonic), config, campaign)
        }
    }
}

/// `firmware-host campaign --plan F --out DIR`: the plan's run config with the mode, the
/// policy and the recording folders the campaign sets, checked before anything opens;
/// a resumed campaign continues at its first trial without a score.
pub fn campaign(plan_path: &Path, out: &Path) -> Result<bool> {
    let plan = LoadedPlan::load(plan_path)?;
    let config_path = plan.run_config_path();
    let mut config = RunConfig::load(&config_path).context("the campaign's run_config")?;
    config.control.mode = match plan.plan.kind {
        Kind::Evaluation => control::RunMode::Evaluation,
        Kind::Collection => control::RunMode::HilCollection,
    };
    if let Some(spec) = &plan.plan.policy {
        config.policy.spec = Some(spec.clone());
    }
    let policy = match (&config.policy.spec, plan.plan.kind) {
        (Some(spec), _) => spec.clone(),
        (None, Kind::Evaluation) => {
            return Err(anyhow!("an evaluation campaign needs a policy: `policy` in the plan or [policy] spec"));
        }
        (None, Kind::Collection) => "operator".into(),
    };
    let setting = match config.bus.transport {
        Transport::Socketcan => "robot",
        Transport::Emulated => "emulated robot (firmware-host emulate)",
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut state = CampaignState::resume_or_new(out, &plan, &policy, setting)?;
    if state.next_pending().is_none() {
        state.write(out, &plan.scene)?;
        eprintln!("campaign: complete ({} trials); nothing to run", state.scored());
        eprintln!("{}", record::evaluation::table(&state.report()).trim_end());
        return Ok(true);
    }
    // Each run of the command records into a folder of its own: nothing a stopped run
    // committed is touched by the next.
    let index = state.sessions.len() as u32;
    let folder = format!("sessions/{index:03}");
    let dir = out.join(&folder);
    if dir.exists() {
        return Err(anyhow!("{} exists but the campaign state does not list it: move it away", dir.display()));
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    if config.recording.dataset.is_some() || plan.plan.kind == Kind::Collection {
        config.recording.dataset = Some(dir.join("dataset"));
    }
    if config.recording.mcap.is_some() {
        config.recording.mcap = Some(dir.join("log.mcap"));
    }
    config.evaluation.report = None;
    config.run.report = Some(dir.join("run.json"));
    config.run.seconds = 0.0;
    config.validate(&config_path)?;
    state.sessions.push(SessionEntry { index, folder });
    run_config(&config, Some(CampaignParts { plan, state, out: out.to_path_buf() }))
}

/// Everything of a run that can fail to open, opened before the drives are enabled: a
/// wrong MCAP path or an unreachable policy is an error while the arms are still off.
struct Opened {
    log: Option<record::mcap_log::McapLog>,
    policy: Option<session::PolicySource>,
    lcm: Option<firmware_host::lcm::station::LcmStation>,
    recorder: Option<firmware_host::hil_recording::HilRecorder>,
    evaluation: Option<EvaluationLog>,
    keyboard: Option<std::sync::mpsc::Receiver<firmware_host::operator::OperatorCommand>>,
    cameras: Option<firmware_host::vision::RobotCameras>,
    live: Option<live::LiveView>,
    /// Restores the terminal when dropped.
    _terminal: Option<firmware_host::operator::TerminalGuard>,
}

fn open_peripherals(
    config: &RunConfig,
    settings: &control::LoopSettings,
    station: &sim_twin::Station,
) -> Result<Opened> {
    let cameras = match &config.cameras.rig {
        Some(path) => {
            let rig = cameras::Rig::load(path).with_context(|| "[cameras] rig")?;
            let wait = std::time::Duration::from_secs_f64(config.cameras.first_frame_timeout_s);
            eprintln!("opening {} cameras from {} ...", rig.cameras.len(), path.display());
            let emulated = (config.bus.transport == Transport::Emulated).then_some(config.bus.emulated_dir.as_path());
            let opened = firmware_host::vision::RobotCameras::open(
                rig,
                config.cameras.policy_image_size,
                wait,
                emulated,
                config.recording.mcap.is_some() || config.live.enabled,
            )
            .with_context(|| format!("[cameras] rig = {}", path.display()))?;
            Some(opened)
        }
        None => None,
    };
    let dataset_cameras = cameras.as_ref().map(|c| c.dataset_cameras()).unwrap_or_default();
    let log = match &config.recording.mcap {
        Some(p) => Some(record::mcap_log::McapLog::create(p).with_context(|| format!("recording to {}", p.display()))?),
        None => None,
    };
    let policy = match &config.policy.spec {
        Some(spec) => {
            let timeout = std::time::Duration::from_secs_f64(config.policy.timeout_s);
            eprintln!("connecting to the policy {spec} ...");
            let key = policy_bridge::openpi::api_key(config.policy.api_key_file.as_deref())
                .map_err(|e| anyhow!("[policy] api_key_file: {e}"))?;
            let transport = policy_bridge::runner::connect(spec, key.as_deref(), timeout)
                .with_context(|| format!("[policy] spec = {spec:?}"))?;
            let mut requester =
                policy_bridge::runner::ChunkRequester::start(transport, settings.chunk_step_ns as f64 * 1e-9);
            requester.margin_steps = config.policy.replan_steps;
            requester.ask_every = config.policy.ask_every_steps;
            Some(session::PolicySource { requester, prompt: config.policy.prompt.clone() })
        }
        None => None,
    };
    let lcm = match config.lcm.enabled {
        true => {
            let session = firmware_host::lcm::auth::new_session();
            let station = firmware_host::lcm::station::LcmStation::start(&config.lcm, session)
                .map_err(|e| anyhow!("[lcm]: {e}"))?;
            if config.lcm.key_file.is_none() {
                eprintln!("lcm: no key_file: state is published, operator messages are refused");
            }
            Some(station)
        }
        false => None,
    };
    let evaluating = settings.mode == control::RunMode::Evaluation;
    let recorder = match &config.recording.dataset {
        Some(dir) => Some(
            firmware_host::hil_recording::HilRecorder::create(dir, &config.recording.task, dataset_cameras)
                .with_context(|| format!("[recording] dataset = {}", dir.display()))?
                .with_source(if evaluating { record::DataSource::Evaluation } else { record::DataSource::Hil }),
        ),
        None => None,
    };
    let evaluation = evaluating.then(|| {
        let task = if config.evaluation.task.is_empty() { &config.recording.task } else { &config.evaluation.task };
        let policy = config.policy.spec.as_deref().unwrap_or("waypoints");
        let log = EvaluationLog::new(&config.evaluation.scene, task, policy);
        // With a start pose the first trial, too, starts at "next" once the arms are there.
        if config.evaluation.start_pose.is_some() { log.awaiting_next() } else { log }
    });
    // Keys (or a foot pedal) on stdin; the terminal is restored when the guard drops.
    let (keyboard, _terminal) = match config.operator.keyboard {
        true => {
            eprintln!("{}", config.operator.keys.help());
            let (rx, guard) = firmware_host::operator::spawn_keyboard(config.operator.keys.clone());
            (Some(rx), Some(guard))
        }
        false => (None, None),
    };
    let live = match config.live.enabled {
        true => {
            let view = live::LiveView::start(config.live.bind, config.live.joint_hz, Some(station.clone()))?;
            let host = config.live.bind.ip();
            eprintln!(
                "live view: ws://{host}:{} (Foxglove: Open connection, Foxglove WebSocket; layout in docs/foxglove-layout.json)",
                view.port()
            );
            Some(view)
        }
        false => None,
    };
    Ok(Opened { log, policy, lcm, recorder, evaluation, keyboard, cameras, live, _terminal })
}

/// What the run's worker collects besides the session report: driver events and the
/// MCAP log's first error.
#[derive(Default)]
struct RunLog {
    driver_events: Vec<serde_json::Value>,
    log_error: Option<String>,
    /// Camera frames to log (`foxglove.CompressedImage`, JPEG cameras).
    frames: Option<firmware_host::vision::FrameFollower>,
    /// Frames of RGB cameras, which the log does not hold (it would have to encode them).
    frames_not_logged: u64,
    /// The station whose arm links the log's `/tf` holds, and when they are next due.
    arms: Option<sim_twin::Station>,
    next_arms_ns: u64,
    /// Whether the log holds the station's URDF yet (written with the first tick, at its
    /// time: a message at 0 would stretch a player's timeline back to the clock's epoch).
    described: bool,
}

/// How often the log holds the arms' link transforms: the policy's rate (50 Hz), enough
/// to replay the motion in a 3D panel without writing 14 transforms every tick.
const ARM_FRAMES_EVERY_NS: u64 = control::POLICY_STEP_NS;

/// `firmware-host run` on an opened station: the peripherals opened, then the drives
/// enabled under a [`DriveGuard`], the session run, the arms braked to rest and disabled.
fn run_on<B: CanBus>(
    mut station: PiperStation<B>,
    config: &RunConfig,
    campaign: Option<CampaignParts>,
) -> Result<bool> {
    let stop = stop_flag()?;
    let station_model = config.station().map_err(|e| anyhow!(e))?;
    let settings = config.loop_settings(&station_model).map_err(|e| anyhow!(e))?;
    let mut opened = open_peripherals(config, &settings, &station_model)?;
    eprintln!("starting the arms on {} and {} ...", config.bus.left, config.bus.right);
    // From the first enable frame on, every way out disables the drives.
    let mut guard = DriveGuard::new(&mut station);
    guard.robot().startup((config.run.startup_timeout_s * 1e9) as u64)?;
    let initial = guard.robot().read_state().map_err(|e| anyhow!("{e}"))?;
    let rt = rt_setup::apply(&RtConfig {
        lock_memory: config.rt.lock_memory,
        fifo_priority: config.rt.fifo_priority,
        cpu: config.rt.cpu,
    });
    eprintln!("real-time setup: {rt}");
    let mut channels = Box::new(LoopChannels::new());
    let (ports, mut client) = channels.split();
    let mut cl = ControlLoop::new(settings.clone(), ports, &initial);
    let mut pacer = WallClockPacer::new(settings.period_ns, (config.rt.spin_us * 1e3) as u64);
    let ticks = (config.run.seconds > 0.0).then(|| (config.run.seconds * 1e9 / settings.period_ns as f64) as u64);
    let frames = opened.log.as_ref().and(opened.cameras.as_ref()).map(|c| c.follower());
    let mut run_log = RunLog { frames, arms: Some(station_model.clone()), ..RunLog::default() };
    // Driver events (bus health, reopens) leave the loop thread through a bounded queue.
    let mut events_queue = heapless::spsc::Queue::<DriverEvent, 64>::new();
    let (mut events_in, mut events_out) = events_queue.split();
    // Leader poses, likewise, when leader arms share the buses.
    let mut leader_queue = heapless::spsc::Queue::<control::JointVector, 8>::new();
    let (mut leader_in, leader_out) = leader_queue.split();
    let mut leader =
        config.operator.leader_arms.then(|| session::LeaderFeed::new(leader_out, config.operator.leader_takeover_rad));
    if let Some(l) = leader.as_mut()
        && config.operator.handover == Handover::WaitForAlignment
    {
        l.align_rad = Some(config.operator.align_rad);
    }
    let follow_leaders = config.operator.leader_arms;
    if settings.mode == control::RunMode::Evaluation {
        eprintln!("evaluation run: takeover and recovery are off; mark each trial success or failure, then next");
    }
    let live_frames = opened.cameras.as_ref().map(|c| c.follower());
    let live = opened.live.take().map(|v| session::live::LiveFeed::new(v, live_frames, config.live.status_hz));
    let peripherals = session::Peripherals {
        live,
        policy: opened.policy.take(),
        lcm: opened.lcm.take(),
        recorder: opened.recorder.take(),
        leader,
        keyboard: opened.keyboard.take(),
        evaluation: opened.evaluation.take(),
        cameras: opened.cameras.take(),
        trials: match (settings.mode, config.evaluation.start_pose) {
            (control::RunMode::Evaluation, Some(pose)) => Some(session::trials::TrialCycle::new(
                pose,
                config.evaluation.start_move_s,
                settings.chunk_step_ns as f64 * 1e-9,
            )),
            _ => None,
        },
        campaign: campaign.map(|c| Campaign::new(c.plan, c.state, c.out, stop.clone())),
    };
    let log = &mut opened.log;
    let report = session::run_threaded(
        SessionParts { cl: &mut cl, client: &mut client, robot: guard.robot(), pacer: &mut pacer },
        &config.motion,
        peripherals,
        initial.position,
        ticks,
        &stop,
        |station| {
            station.drain_events(|e| {
                let _ = events_in.enqueue(e);
            });
            if follow_leaders && let Some(pose) = station.leader_target(firmware_host::operator::LEADER_MAX_AGE_NS) {
                let _ = leader_in.enqueue(pose);
            }
        },
        |tick, event| log_to_mcap(log.as_mut(), &mut run_log, &mut events_out, tick, event),
        session::StatusLine::every(config.run.status_every_s),
    );
    // The controlled stop, then the drives off (2 s of braking at most).
    let max_brake_ticks = 2_000_000_000 / settings.period_ns.max(1);
    let parts = SessionParts { cl: &mut cl, client: &mut client, robot: guard.robot(), pacer: &mut pacer };
    let at_rest = session::brake_to_rest(parts, max_brake_ticks);
    while let Some(e) = events_out.dequeue() {
        run_log.driver_events.push(serde_json::to_value(e).unwrap_or_default());
    }
    guard.robot().drain_events(|e| run_log.driver_events.push(serde_json::to_value(e).unwrap_or_default()));
    let counters = guard.robot().counters();
    guard.disable().map_err(|e| anyhow!("disabling the drives: {e}"))?;
    if let Some(l) = opened.log.take() {
        l.finish().context("finishing the MCAP log")?;
    }
    let out = serde_json::json!({
        "session": report,
        "bus_counters": {"left": counters[0], "right": counters[1]},
        "driver_events": run_log.driver_events,
        "interrupted": stop.load(Ordering::Relaxed),
        "at_rest_when_disabled": at_rest,
        "recording_error": run_log.log_error,
        "camera_frames_not_logged": run_log.frames_not_logged,
    });
    write_reports(config, &report, &out)?;
    Ok(true)
}

/// The worker's logging of one tick record or event (and of the driver's events) to
/// the MCAP log; the first error is kept, the run goes on.
fn log_to_mcap(
    log: Option<&mut record::mcap_log::McapLog>,
    run_log: &mut RunLog,
    events_out: &mut heapless::spsc::Consumer<'_, DriverEvent>,
    tick: Option<&control::TickRecord>,
    event: Option<&control::TimedEvent>,
) {
    let mut log = log;
    while let Some(e) = events_out.dequeue() {
        let text = serde_json::to_string(&e).unwrap_or_default();
        eprintln!("driver: {text}");
        if let Some(l) = log.as_deref_mut() {
            let now = tick.map_or(0, |t| t.time_ns);
            if let Err(err) = l.log_message(now, 3, "driver", &text, 0) {
                run_log.log_error.get_or_insert(err.to_string());
            }
        }
        run_log.driver_events.push(serde_json::to_value(e).unwrap_or_default());
    }
    let Some(l) = log else { return };
    if tick.is_some()
        && let Some(follower) = run_log.frames.as_mut()
    {
        for (camera, f) in follower.new_frames() {
            if f.format != cameras::PixelFormat::Jpeg {
                run_log.frames_not_logged += 1;
                continue;
            }
            if let Err(e) = l.log_image(camera, f.taken_ns(), "jpeg", &f.data) {
                run_log.log_error.get_or_insert(e.to_string());
            }
        }
    }
    if let (Some(t), Some(station), false) = (tick, run_log.arms.as_ref(), run_log.described) {
        run_log.described = true;
        if let Err(e) = l.log_robot_description(t.time_ns, &station.robot_description()) {
            run_log.log_error.get_or_insert(e.to_string());
        }
    }
    if let (Some(t), Some(station)) = (tick, run_log.arms.as_ref())
        && t.time_ns >= run_log.next_arms_ns
    {
        // On a 20 ms grid from the first: a tick a little early or late does not skip a step.
        run_log.next_arms_ns = control::timing::next_on_grid(run_log.next_arms_ns, ARM_FRAMES_EVERY_NS, t.time_ns);
        let frames = station.frame_transforms(&t.state.position);
        let items = frames.iter().map(|f| (f.parent.as_str(), f.child.as_str(), f.translation, f.rotation));
        if let Err(e) = l.log_transforms(t.time_ns, items) {
            run_log.log_error.get_or_insert(e.to_string());
        }
    }
    let r = match (tick, event) {
        (Some(t), _) => l.log_tick(t),
        (_, Some(e)) => l.log_event(e),
        _ => Ok(()),
    };
    if let Err(e) = r {
        run_log.log_error.get_or_insert(e.to_string());
    }
}

/// The evaluation report and the run report (files), and the run report's JSON line.
fn write_reports(config: &RunConfig, report: &session::SessionReport, out: &serde_json::Value) -> Result<()> {
    if let (Some(path), Some(eval)) = (&config.evaluation.report, &report.evaluation) {
        std::fs::write(path, serde_json::to_string_pretty(eval)?)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("{}", record::evaluation::table(eval).trim_end());
    }
    if let Some(p) = &config.run.report {
        std::fs::write(p, serde_json::to_string_pretty(out)?).with_context(|| format!("writing {}", p.display()))?;
    }
    emit(&serde_json::to_string(out)?);
    Ok(())
}

/// `firmware-host emulate --config F`.
pub fn emulate(path: &Path) -> Result<bool> {
    let config = EmulateConfig::load(path)?;
    if config.bus.transport != Transport::Emulated {
        return Err(anyhow!("{}: bus.transport must be \"emulated\" for the emulator", path.display()));
    }
    let scene = sim_twin::Scene::load(&config.twin.scene).context("twin.scene")?;
    let station = config.twin.station()?;
    let twin = sim_twin::Twin::new(scene, station, config.twin.seed)?;
    let names = [config.bus.left.as_str(), config.bus.right.as_str()];
    let mut emulator =
        Emulator::new(twin, &config.bus.emulated_dir, names, config.emulator.clone(), config.run.control_socket)?;
    let stop = stop_flag()?;
    let mut cameras = match &config.cameras.rig {
        Some(path) => {
            let rig = cameras::Rig::load(path).context("[cameras] rig")?;
            let served = firmware_host::emulator::cameras::EmulatedCameras::start(
                emulator.twin(),
                &rig,
                &config.bus.emulated_dir,
            )
            .with_context(|| format!("[cameras] rig = {}", path.display()))?;
            eprintln!("serving {} emulated cameras", rig.cameras.len());
            Some(served)
        }
        None => None,
    };
    let mut session = match config.session.clone() {
        Some(settings) => {
            let s = firmware_host::emulator::session::EmulatedSession::start(settings, &config.lcm, emulator.twin())
                .context("[session]")?;
            eprintln!("emulated evaluation session: waiting for the robot process at the start pose");
            Some(s)
        }
        None => None,
    };
    let mut live = match config.live.enabled {
        true => {
            let view =
                live::LiveView::start(config.live.bind, config.live.joint_hz, Some(emulator.twin().station().clone()))?;
            eprintln!(
                "emulator live view: ws://{}:{} (the twin: its arms, objects and session)",
                config.live.bind.ip(),
                view.port()
            );
            Some(EmulatorView::new(view, &config.live))
        }
        false => None,
    };
    eprintln!("emulating both arms on {} and {} in {}", names[0], names[1], config.bus.emulated_dir.display());
    let seconds = (config.run.seconds > 0.0).then_some(config.run.seconds);
    let (mut camera_error, mut report_error, mut reported) = (None, None, 0);
    let late = emulator.run_realtime_with(&stop, seconds, |twin, now_ns, silent_cameras| {
        if let Some(c) = cameras.as_mut()
            && camera_error.is_none()
            && let Err(e) = c.on_step(twin, now_ns, silent_cameras)
        {
            eprintln!("emulated cameras stopped: {e:#}");
            camera_error = Some(format!("{e:#}"));
        }
        if let Some(v) = live.as_mut() {
            v.on_step(twin, now_ns, session.as_ref());
        }
        if let Some(s) = session.as_mut() {
            s.on_step(twin, now_ns);
            // The report after every trial: a session cut short keeps what it scored.
            if s.trials().len() > reported {
                reported = s.trials().len();
                if let Err(e) = s.write_report() {
                    report_error.get_or_insert(format!("{e:#}"));
                }
                if s.done() {
                    eprintln!("{}", record::evaluation::table(&s.report()).trim_end());
                }
            }
        }
    });
    if let Some(s) = session.as_ref() {
        s.write_report().context("[session] report")?;
    }
    let out = serde_json::json!({
        "stats": emulator.stats(),
        "late_steps": late,
        "time_s": emulator.time_ns() as f64 * 1e-9,
        "camera_frames": cameras.as_ref().map(|c| c.frames.clone()),
        "camera_frames_withheld": cameras.as_ref().map(|c| c.withheld.clone()),
        "camera_error": camera_error,
        "live": live.as_ref().map(|v| v.view.stats()),
        "session": session.as_ref().map(|s| serde_json::json!({
            "trials": s.trials().len(),
            "done": s.done(),
            "aborted": s.aborted,
            "report_error": report_error,
        })),
    });
    emit(&serde_json::to_string(&out)?);
    Ok(true)
}

/// The emulator's live view: the twin's arms (their true joint positions) and objects at
/// `[live] joint_hz`, the status (the session's trials) at `status_hz`.
struct EmulatorView {
    view: live::LiveView,
    every_ns: u64,
    status_every_ns: u64,
    next_ns: u64,
    next_status_ns: u64,
}

impl EmulatorView {
    fn new(view: live::LiveView, config: &firmware_host::config::LiveSection) -> EmulatorView {
        let every = |hz: f64| (1e9 / hz.max(0.1)) as u64;
        EmulatorView {
            view,
            every_ns: every(config.joint_hz),
            status_every_ns: every(config.status_hz),
            next_ns: 0,
            next_status_ns: 0,
        }
    }

    fn on_step(
        &mut self,
        twin: &sim_twin::Twin,
        now_ns: u64,
        session: Option<&firmware_host::emulator::session::EmulatedSession>,
    ) {
        if now_ns >= self.next_ns {
            self.next_ns = control::timing::next_on_grid(self.next_ns, self.every_ns, now_ns);
            self.view.arms(now_ns, &twin.measured_state().position);
            self.view.objects(now_ns, twin.named_object_poses());
        }
        if now_ns >= self.next_status_ns {
            self.next_status_ns = control::timing::next_on_grid(self.next_status_ns, self.status_every_ns, now_ns);
            let trials = session.map(|s| s.trials());
            self.view.status(record::log_messages::SessionStatus {
                time_ns: now_ns,
                source: "twin".into(),
                elapsed_s: now_ns as f64 * 1e-9,
                faults: "none".into(),
                trial: trials.map(|t| format!("{} judged", t.len())).unwrap_or_default(),
                last_mark: trials
                    .and_then(|t| t.last())
                    .map(|t| format!("{} {}", t.task, if t.success { "success" } else { "failure" }))
                    .unwrap_or_default(),
                ..Default::default()
            });
        }
    }
}

/// `firmware-host probe --config F`: see [`firmware_host::probe`]. Prints the table;
/// true when the station is ready.
pub fn probe(path: &Path, seconds: f64, record: Option<&Path>, report: Option<&Path>) -> Result<bool> {
    use firmware_host::probe::{self, ListenOnly};
    if !(seconds.is_finite() && (0.2..=60.0).contains(&seconds)) {
        return Err(anyhow!("--seconds: {seconds} is invalid, expected 0.2 to 60 s"));
    }
    let config = RunConfig::load(path)?;
    let names = [config.bus.left.as_str(), config.bus.right.as_str()];
    // Files are created before listening, so a bad path fails before the window.
    let mut record_file =
        record.map(|p| std::fs::File::create(p).with_context(|| format!("--record {}", p.display()))).transpose()?;
    let mut traffic = record_file.is_some().then(probe::Traffic::new);
    let heard = match config.bus.transport {
        Transport::Socketcan => {
            let interfaces = names.map(|n| Some(probe::interface::read(n)));
            let mut buses = [ListenOnly::new(open_socketcan(names[0])?), ListenOnly::new(open_socketcan(names[1])?)];
            (probe::listen(&mut buses, seconds, traffic.as_mut()), interfaces)
        }
        Transport::Emulated => {
            let dir = &config.bus.emulated_dir;
            let open = |n| EmulatedBus::open(dir, n, BusSide::Host).map(ListenOnly::new);
            let mut buses = [open(names[0])?, open(names[1])?];
            (probe::listen(&mut buses, seconds, traffic.as_mut()), [None, None])
        }
    };
    let ((captures, queries), interfaces) = heard;
    let result = probe::assess(&captures, queries, interfaces, names, &config).context("[loop.limits]")?;
    if let (Some(file), Some(frames)) = (record_file.as_mut(), traffic.as_ref()) {
        use std::io::Write;
        let mut out = std::io::BufWriter::new(file);
        writeln!(out, "# firmware-host probe: every frame heard, and the firmware queries sent (4AF#01...)")?;
        probe::listen::write_candump(&mut out, frames)?;
        out.flush().context("--record")?;
    }
    if let Some(p) = report {
        std::fs::write(p, serde_json::to_string_pretty(&result)?)
            .with_context(|| format!("--report {}", p.display()))?;
    }
    emit(&result.table());
    Ok(result.ready)
}

/// `firmware-host inject --dir D words...`.
pub fn inject(dir: &Path, command: &str) -> Result<bool> {
    firmware_host::emulator::faults::parse_command(command).map_err(|e| anyhow!("{command:?}: {e}"))?;
    let socket = std::os::unix::net::UnixDatagram::unbound()?;
    let path = dir.join("emulator.ctl");
    socket
        .send_to(command.as_bytes(), &path)
        .with_context(|| format!("no emulator listens on {} (is `firmware-host emulate` running?)", path.display()))?;
    Ok(true)
}
