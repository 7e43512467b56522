//! The TOML files of `firmware-host run` and `firmware-host emulate`. Unknown keys are
//! errors that name the key; every default is written here.
//!
//! ```toml
//! # run.toml
//! [bus]
//! transport = "socketcan"      # socketcan (the robot) | emulated (the emulator)
//! left = "can0"
//! right = "can1"
//! emulated_dir = "/tmp/embodirsi-can"
//! [driver]                     # firmware_host::driver::DriverConfig
//! command_mode = "joint_position"
//! [loop]                       # control::LoopConfig: rate, watchdog, gates, limits
//! rate_hz = 500.0
//! [rt]                         # real-time setup of the loop thread
//! lock_memory = true
//! fifo_priority = 80
//! [run]
//! seconds = 10.0               # 0: until SIGINT / SIGTERM
//! startup_timeout_s = 3.0
//! report = "run-report.json"
//! [recording]
//! mcap = "run.mcap"
//! # dataset = "hil-dataset"  # LeRobot v3.0, episodes ended by the operator's marks
//! # task = "Put the pencil case in the metal box."
//! [policy]                     # an out-of-process policy: shm:NAME or ws://HOST:PORT
//! # spec = "shm:my-policy"
//! [lcm]                        # state out (robot_state_t), operator commands and events in
//! enabled = false
//! url = "udpm://239.255.76.67:7667?ttl=0"
//! interface = "127.0.0.1"      # the interface the group is joined and sent on
//! # key_file = "/etc/embodirsi/lcm.key"  # mode 600; without it operator messages are refused
//! [operator]
//! # leader_arms = true         # teaching-mode leaders on the followers' buses
//! # leader_takeover_rad = 0.2  # moving a leader this far takes over
//! handover = "ramp"            # ramp | wait_for_alignment (then align_rad = 0.1)
//! keyboard = false             # keys (or a foot pedal's key) on stdin: t r space s f x n e a
//! [cameras]                    # images to the policy and into the dataset
//! # rig = "rig.toml"           # cameras/rigs/aloha.toml is the format; unset: no cameras
//! policy_image_size = 224      # square images the policy gets, padded (openpi: 224)
//! first_frame_timeout_s = 5.0  # each camera's first frame, before the drives are enabled
//! [evaluation]                 # with [loop] mode = "evaluation": trials scored by marks
//! # report = "eval.json"
//! [motion]                     # without a policy: waypoints as policy chunks
//! waypoints = [{ at_s = 2.0, position = [0.0, 1.0, -1.0, 0.0, 0.3, 0.0, 1.0, 0.0, 1.0, -1.0, 0.0, 0.3, 0.0, 1.0] }]
//! ```

use std::path::{Path, PathBuf};

use control::LoopConfig;
use serde::{Deserialize, Serialize};

use crate::driver::DriverConfig;
use crate::emulator::EmulatorSettings;
use crate::session::WaypointScript;

/// Which CAN backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// Linux SocketCAN interfaces.
    #[default]
    Socketcan,
    /// The emulated bus (Unix datagram sockets in `emulated_dir`).
    Emulated,
}

/// The two buses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    /// Backend.
    pub transport: Transport,
    /// Interface of the left arm.
    pub left: String,
    /// Interface of the right arm.
    pub right: String,
    /// Directory of the emulated bus's sockets.
    pub emulated_dir: PathBuf,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            transport: Transport::Socketcan,
            left: "can0".into(),
            right: "can1".into(),
            emulated_dir: PathBuf::from("/tmp/embodirsi-can"),
        }
    }
}

/// Real-time setup of the loop thread.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSection {
    /// mlockall.
    pub lock_memory: bool,
    /// SCHED_FIFO priority 1..=99.
    pub fifo_priority: Option<i32>,
    /// CPU to pin the loop thread to.
    pub cpu: Option<usize>,
    /// Busy-wait before each deadline, us.
    pub spin_us: f64,
}

impl Default for RtSection {
    fn default() -> Self {
        RtSection { lock_memory: false, fifo_priority: None, cpu: None, spin_us: 300.0 }
    }
}

/// How long and what to write.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Seconds to run; 0 runs until SIGINT / SIGTERM.
    pub seconds: f64,
    /// Startup (feedback and enable confirmed) must finish within this, s.
    pub startup_timeout_s: f64,
    /// Write the session report (JSON) here.
    pub report: Option<PathBuf>,
    /// A status line on stderr this often, s (who has the arms, the trial, episodes,
    /// the last mark, faults, drops); 0: none.
    pub status_every_s: f64,
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection { seconds: 0.0, startup_timeout_s: 3.0, report: None, status_every_s: 5.0 }
    }
}

/// Recording.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingSection {
    /// MCAP log of tick records and events (Foxglove schemas).
    pub mcap: Option<PathBuf>,
    /// LeRobot dataset (new folder) of the HIL episodes, ended by the operator's marks.
    pub dataset: Option<PathBuf>,
    /// The instruction of the recorded episodes.
    pub task: String,
}

/// The out-of-process policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicySection {
    /// `shm:NAME` (shared memory) or `ws://HOST:PORT` (an openpi policy server); unset:
    /// the arms follow `[motion]` waypoints.
    pub spec: Option<String>,
    /// A file holding the `Authorization: Api-Key` for an openpi server, only its owner
    /// may read it (default: the EMBODIRSI_API_KEY environment variable).
    pub api_key_file: Option<PathBuf>,
    /// Longest wait to connect and for one reply, s.
    pub timeout_s: f64,
    /// Ask for the next chunk this many policy steps before the current one runs out,
    /// beyond the measured round trip (25 re-plans every half chunk of 50).
    pub replan_steps: u64,
    /// Ask at fixed steps instead, every this many policy steps (as `embodirsi eval
    /// --replan-steps N` and openpi's ALOHA runtime ask); a reply is used from the step it
    /// arrives. Unset: ask by `replan_steps` and the round trip.
    pub ask_every_steps: Option<u64>,
    /// Instruction sent with each observation.
    pub prompt: String,
}

impl Default for PolicySection {
    fn default() -> Self {
        PolicySection {
            spec: None,
            api_key_file: None,
            timeout_s: 5.0,
            replan_steps: 25,
            ask_every_steps: None,
            prompt: String::new(),
        }
    }
}

/// What the follower does when the operator takes over with the leader far from it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Handover {
    /// Take over at once: the loop blends from the follower's pose to the leader's over
    /// the handover blend and the limiter keeps every joint within its rate limits.
    #[default]
    Ramp,
    /// Take over only once the operator has brought every leader joint within
    /// `align_rad` of the follower (the follower holds the policy's control till then).
    WaitForAlignment,
}

/// Operator input: leader arms, keyboard / foot pedal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorSection {
    /// Leader arms (teaching mode) share the followers' buses and are followed during takeover.
    pub leader_arms: bool,
    /// Take over when a leader joint moves this far from its resting pose, rad (0: only
    /// on an operator event).
    pub leader_takeover_rad: f64,
    /// Ramp to a far leader, or wait until the operator aligns it.
    pub handover: Handover,
    /// Alignment for `handover = "wait_for_alignment"`: largest leader-follower joint
    /// difference, rad.
    pub align_rad: f64,
    /// Read operator keys (a keyboard, or a USB foot pedal that sends a key) on standard input.
    pub keyboard: bool,
    /// Which key does what.
    pub keys: crate::operator::KeyMap,
}

impl Default for OperatorSection {
    fn default() -> Self {
        OperatorSection {
            leader_arms: false,
            leader_takeover_rad: 0.0,
            handover: Handover::Ramp,
            align_rad: 0.1,
            keyboard: false,
            keys: crate::operator::KeyMap::default(),
        }
    }
}

/// An evaluation run (`[loop] mode = "evaluation"`): where its report goes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluationSection {
    /// The evaluation report (JSON, the format of `embodirsi eval`).
    pub report: Option<PathBuf>,
    /// Scene name in the report.
    pub scene: String,
    /// Task id in the report (e.g. `S1-2`; the recording task text when empty).
    pub task: String,
    /// Where every trial starts: joint positions (rad; grippers 0 = closed .. 1 = open),
    /// ALOHA order. With it, the arms are braked and moved there after each trial's mark
    /// (and before the first), and a trial starts at the operator's "next" once they
    /// are there, as ALOHA's evaluations reset the arms; without it, the first trial
    /// starts with the run and each one where the last ended.
    pub start_pose: Option<[f64; 14]>,
    /// How long the move to `start_pose` takes, s (the limiter caps it further).
    pub start_move_s: f64,
}

impl Default for EvaluationSection {
    fn default() -> Self {
        EvaluationSection {
            report: None,
            scene: "robot".into(),
            task: String::new(),
            start_pose: None,
            start_move_s: 3.0,
        }
    }
}

/// The cameras.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CamerasSection {
    /// The camera rig file (TOML; the shipped `cameras/rigs/aloha.toml` shows the
    /// format); unset: the run has no cameras.
    pub rig: Option<PathBuf>,
    /// Side of the square images each observation carries to the policy, px (openpi's
    /// ALOHA policies: 224; the built-in policy reduces any size to its own).
    pub policy_image_size: usize,
    /// Longest wait for each camera's first frame at start-up, s.
    pub first_frame_timeout_s: f64,
}

impl Default for CamerasSection {
    fn default() -> Self {
        CamerasSection { rig: None, policy_image_size: 224, first_frame_timeout_s: 5.0 }
    }
}

/// `firmware-host run --config F`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Buses.
    pub bus: BusConfig,
    /// Driver.
    pub driver: DriverConfig,
    /// Control loop.
    #[serde(rename = "loop")]
    pub control: LoopConfig,
    /// Real-time setup.
    pub rt: RtSection,
    /// Duration, report.
    pub run: RunSection,
    /// Recording.
    pub recording: RecordingSection,
    /// Motion source without a policy.
    pub motion: WaypointScript,
    /// The policy.
    pub policy: PolicySection,
    /// LCM: state out, operator commands and events in.
    pub lcm: crate::lcm::station::LcmConfig,
    /// Operator input.
    pub operator: OperatorSection,
    /// Evaluation runs.
    pub evaluation: EvaluationSection,
    /// Cameras.
    pub cameras: CamerasSection,
    /// The live view (Foxglove WebSocket).
    pub live: LiveSection,
    /// The station: mounts, table, joint limits (the twin's station file).
    pub station: StationSection,
}

/// `[station]`: the robot's station, in the twin's station-file format (`sim-twin`'s
/// `station::file`), so that the robot process, the twin, the planner and the emulator
/// read one file. The robot process takes from it the arms' forward kinematics (the
/// `/tf` frames and URDF of its MCAP log and live view) and the joint ranges: the loop's
/// `[loop.limits]` are narrowed to them before the first enable. Default: the Cobot Magic
/// layout with Piper arms.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StationSection {
    /// The station file (TOML); none: the default layout.
    pub file: Option<PathBuf>,
}

/// The live view: a Foxglove WebSocket server with the MCAP log's topics and the
/// session's status (`/session`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveSection {
    /// Serve it.
    pub enabled: bool,
    /// Address and port; loopback unless set wider on purpose (port 0: any free one,
    /// printed at start).
    pub bind: std::net::SocketAddr,
    /// Joint states per second to clients (the loop's ticks, decimated).
    pub joint_hz: f64,
    /// Session status messages per second.
    pub status_hz: f64,
}

impl LiveSection {
    /// The emulator's default: as the robot process's, on the next port.
    pub fn emulator() -> LiveSection {
        LiveSection { bind: std::net::SocketAddr::from(([127, 0, 0, 1], 8766)), ..LiveSection::default() }
    }
}

impl Default for LiveSection {
    fn default() -> Self {
        LiveSection {
            enabled: false,
            bind: std::net::SocketAddr::from(([127, 0, 0, 1], 8765)),
            joint_hz: 50.0,
            status_hz: 2.0,
        }
    }
}

/// The emulated station.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TwinSection {
    /// Scene: s1, s2, s3 or a scene TOML file.
    pub scene: String,
    /// Reset seed.
    pub seed: u64,
    /// Arm model (piper; vx300s for the original ALOHA's geometry).
    pub arm: String,
    /// A lab's station file (mounts, table, home pose, joint limits, and its arm model,
    /// which `arm` must name too); unset: the default layout of `arm`.
    pub station: Option<PathBuf>,
}

impl Default for TwinSection {
    fn default() -> Self {
        TwinSection { scene: "s1".into(), seed: 0, arm: "piper".into(), station: None }
    }
}

impl TwinSection {
    /// The station behind the emulated arms: the station file's, or the default layout
    /// of `arm`.
    pub fn station(&self) -> anyhow::Result<sim_twin::Station> {
        use anyhow::Context;
        let kind = sim_twin::ArmKind::from_name(&self.arm).context("twin.arm")?;
        let Some(file) = &self.station else { return Ok(sim_twin::Station::new(kind)?) };
        let station = sim_twin::Station::load(file).context("twin.station")?;
        if station.kind != kind {
            anyhow::bail!(
                "twin.arm = {:?}, but the station file {} is of {:?} arms: name the same model in both",
                self.arm,
                file.display(),
                station.kind.name()
            );
        }
        Ok(station)
    }
}

/// How long the emulator runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulateRunSection {
    /// Seconds; 0 runs until SIGINT / SIGTERM.
    pub seconds: f64,
    /// Read run-time fault commands from `<emulated_dir>/emulator.ctl`.
    pub control_socket: bool,
}

impl Default for EmulateRunSection {
    fn default() -> Self {
        EmulateRunSection { seconds: 0.0, control_socket: true }
    }
}

/// `firmware-host emulate --config F`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulateConfig {
    /// Buses (`transport` must be `emulated`).
    pub bus: BusConfig,
    /// The twin behind the arms.
    pub twin: TwinSection,
    /// Rates and faults.
    pub emulator: EmulatorSettings,
    /// Duration.
    pub run: EmulateRunSection,
    /// Cameras: the twin's renders of the rig, served to the robot process.
    pub cameras: EmulateCamerasSection,
    /// LCM, as the robot process's `[lcm]`: an emulated session talks on it as an operator.
    pub lcm: crate::lcm::station::LcmConfig,
    /// An emulated evaluation session (resets, next, the twin's verdict, the report).
    pub session: Option<crate::emulator::session::SessionSettings>,
    /// The emulated scene's live view: the twin's arms (their true joint positions), its
    /// objects and the session's trials, on a port of its own (8766 by default; the
    /// robot process's view is 8765).
    #[serde(default = "LiveSection::emulator")]
    pub live: LiveSection,
}

/// The emulator's cameras.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulateCamerasSection {
    /// The rig file whose cameras the twin renders (the run's rig, with `emulated =
    /// true` sources); unset: no cameras.
    pub rig: Option<PathBuf>,
}

/// A config file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        cause: std::io::Error,
    },
    /// Not valid TOML for this file, or a value out of range.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong (names the key).
        message: String,
    },
}

fn read(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|cause| ConfigError::Io { path: path.into(), cause })
}

fn parse<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::Invalid { path: path.into(), message: e.to_string() })
}

impl RunConfig {
    /// Reads and checks a run config.
    pub fn load(path: &Path) -> Result<RunConfig, ConfigError> {
        Self::from_toml_str(&read(path)?, path)
    }

    /// Parses and checks run-config text; `path` names it in messages and anchors nothing
    /// else (files the config names are opened as written).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<RunConfig, ConfigError> {
        let c: RunConfig = parse(text, path)?;
        c.validate(path)?;
        Ok(c)
    }

    /// The station of `[station]`: its file's, or the default layout. The drivers speak
    /// the Piper's CAN protocol: a station of other arms is an error.
    pub fn station(&self) -> Result<sim_twin::Station, String> {
        let station = match &self.station.file {
            Some(file) => sim_twin::Station::load(file).map_err(|e| format!("station.file: {e}"))?,
            None => sim_twin::Station::new(sim_twin::ArmKind::Piper).map_err(|e| e.to_string())?,
        };
        if station.kind != sim_twin::ArmKind::Piper {
            return Err(format!(
                "station.file: its arms are {:?}, but this robot process drives AgileX Piper arms (CAN)",
                station.kind.name()
            ));
        }
        Ok(station)
    }

    /// The loop's settings with each arm joint's range narrowed to `station`'s (a
    /// `[loop.limits]` range wider than the station allows is cut to it; one that does
    /// not meet it is an error naming the joint).
    pub fn loop_settings(&self, station: &sim_twin::Station) -> Result<control::LoopSettings, String> {
        let mut control = self.control.clone();
        let ranges = station.model.joint_ranges();
        for (side, arm) in [("left", &mut control.limits.left), ("right", &mut control.limits.right)] {
            let joints = [
                &mut arm.waist,
                &mut arm.shoulder,
                &mut arm.elbow,
                &mut arm.forearm_roll,
                &mut arm.wrist_angle,
                &mut arm.wrist_rotate,
            ];
            for ((limit, (lo, hi)), name) in joints.into_iter().zip(ranges).zip(control::joint::ARM_JOINT_NAMES) {
                let (min, max) = (limit.min.max(lo), limit.max.min(hi));
                if min > max {
                    return Err(format!(
                        "loop.limits.{side}.{name} = [{}, {}] rad lies outside the station's range [{lo}, {hi}] rad",
                        limit.min, limit.max
                    ));
                }
                (limit.min, limit.max) = (min, max);
            }
        }
        control.validate().map_err(|e| format!("[loop]: {e}"))
    }

    /// Checks a run config (one read from `path`, perhaps changed since: a campaign sets
    /// its mode, policy and recording folders).
    pub fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let c = self;
        let invalid = |message: String| ConfigError::Invalid { path: path.into(), message };
        let station = c.station().map_err(invalid)?;
        c.loop_settings(&station).map_err(invalid)?;
        c.motion.validate().map_err(invalid)?;
        if !c.run.seconds.is_finite() || c.run.seconds < 0.0 {
            return Err(invalid(format!("run.seconds = {}: expected 0 (until SIGINT) or a duration", c.run.seconds)));
        }
        if !(c.run.startup_timeout_s > 0.0 && c.run.startup_timeout_s <= 60.0) {
            return Err(invalid(format!("run.startup_timeout_s = {}: expected (0, 60] s", c.run.startup_timeout_s)));
        }
        if c.driver.speed_percent > 100 {
            return Err(invalid(format!("driver.speed_percent = {}: expected 0..=100", c.driver.speed_percent)));
        }
        let stroke_ok = c.driver.gripper_stroke_mm.is_finite() && c.driver.gripper_stroke_mm > 0.0;
        if !stroke_ok || !(0.0..=5.0).contains(&c.driver.gripper_effort_nm) {
            return Err(invalid("driver.gripper_stroke_mm must be > 0 and gripper_effort_nm within 0..=5".into()));
        }
        c.operator.keys.validate().map_err(invalid)?;
        if !(c.operator.align_rad.is_finite() && c.operator.align_rad > 0.0 && c.operator.align_rad <= 1.0) {
            return Err(invalid(format!("operator.align_rad = {}: expected (0, 1] rad", c.operator.align_rad)));
        }
        if c.operator.handover == Handover::WaitForAlignment && !c.operator.leader_arms {
            return Err(invalid("operator.handover = \"wait_for_alignment\" needs operator.leader_arms = true".into()));
        }
        if c.evaluation.start_pose.is_some() && c.control.mode != control::RunMode::Evaluation {
            return Err(invalid("evaluation.start_pose needs [loop] mode = \"evaluation\"".into()));
        }
        if c.bus.left == c.bus.right {
            return Err(invalid(format!(
                "bus.left and bus.right are both {:?}: each arm needs its own bus",
                c.bus.left
            )));
        }
        if let Some(p) = c.rt.fifo_priority
            && !(1..=99).contains(&p)
        {
            return Err(invalid(format!("rt.fifo_priority = {p}: expected 1..=99")));
        }
        c.check_numbers().map_err(invalid)?;
        Ok(())
    }

    /// Every number a run uses after the drives are enabled, checked before they are:
    /// finite, in range, named when not.
    fn check_numbers(&self) -> Result<(), String> {
        let within = |name: &str, x: f64, lo: f64, hi: f64, what: &str| {
            if x.is_finite() && x >= lo && x <= hi { Ok(()) } else { Err(format!("{name} = {x}: expected {what}")) }
        };
        within("policy.timeout_s", self.policy.timeout_s, 1e-3, 600.0, "a time in [0.001, 600] s")?;
        policy_bridge::openpi::api_key(self.policy.api_key_file.as_deref())
            .map_err(|e| format!("policy.api_key_file: {e}"))?;
        if let Some(n) = self.policy.ask_every_steps
            && !(1..=control::MAX_CHUNK_LEN as u64).contains(&n)
        {
            return Err(format!("policy.ask_every_steps = {n}: expected 1..={} steps", control::MAX_CHUNK_LEN));
        }
        if self.policy.replan_steps as usize > control::MAX_CHUNK_LEN {
            return Err(format!(
                "policy.replan_steps = {}: expected at most a chunk ({} steps)",
                self.policy.replan_steps,
                control::MAX_CHUNK_LEN
            ));
        }
        let period_us = 1e6 / self.control.rate_hz;
        within("rt.spin_us", self.rt.spin_us, 0.0, period_us, "0 ..= one loop period, us")?;
        within("lcm.state_hz", self.lcm.state_hz, 1.0, 1000.0, "a rate in [1, 1000] Hz")?;
        within("operator.leader_takeover_rad", self.operator.leader_takeover_rad, 0.0, 3.2, "0 ..= 3.2 rad")?;
        within("cameras.first_frame_timeout_s", self.cameras.first_frame_timeout_s, 0.01, 60.0, "(0, 60] s")?;
        if !(1..=cameras::rig::MAX_SIDE).contains(&self.cameras.policy_image_size) {
            return Err(format!(
                "cameras.policy_image_size = {}: expected 1..={} px",
                self.cameras.policy_image_size,
                cameras::rig::MAX_SIDE
            ));
        }
        within("evaluation.start_move_s", self.evaluation.start_move_s, 0.1, 60.0, "a time in [0.1, 60] s")?;
        within("run.status_every_s", self.run.status_every_s, 0.0, 3600.0, "0 (off) ..= 3600 s")?;
        within("live.joint_hz", self.live.joint_hz, 1.0, 1000.0, "a rate in [1, 1000] Hz")?;
        within("live.status_hz", self.live.status_hz, 0.1, 100.0, "a rate in [0.1, 100] Hz")?;
        if let Some(pose) = &self.evaluation.start_pose {
            let limits = self.control.limits.to_joint_limits().map_err(|e| format!("[loop.limits]: {e}"))?;
            for (j, q) in pose.iter().enumerate() {
                let l = limits.joint(j);
                within(&format!("evaluation.start_pose[{j}]"), *q, l.min, l.max, "within the joint's limits")?;
            }
        }
        if let Some(rig) = &self.cameras.rig {
            cameras::Rig::load(rig).map_err(|e| format!("cameras.rig: {e}"))?;
        }
        if self.lcm.enabled
            && let Some(path) = &self.lcm.key_file
        {
            crate::lcm::auth::OperatorKey::load(path).map_err(|e| format!("lcm.key_file: {e}"))?;
        }
        Ok(())
    }
}

impl EmulateConfig {
    /// Reads and checks an emulator config.
    pub fn load(path: &Path) -> Result<EmulateConfig, ConfigError> {
        Self::from_toml_str(&read(path)?, path)
    }

    /// Parses and checks emulator-config text; `path` names it in messages.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<EmulateConfig, ConfigError> {
        let c: EmulateConfig = parse(text, path)?;
        let invalid = |message: String| ConfigError::Invalid { path: path.into(), message };
        if c.bus.left == c.bus.right {
            return Err(invalid(format!("bus.left and bus.right are both {:?}", c.bus.left)));
        }
        if !(c.emulator.feedback_hz > 0.0 && c.emulator.feedback_hz <= 1000.0) {
            return Err(invalid(format!("emulator.feedback_hz = {}: expected (0, 1000]", c.emulator.feedback_hz)));
        }
        if !(c.emulator.status_hz > 0.0 && c.emulator.status_hz <= 1000.0) {
            return Err(invalid(format!("emulator.status_hz = {}: expected (0, 1000]", c.emulator.status_hz)));
        }
        if !c.run.seconds.is_finite() || c.run.seconds < 0.0 {
            return Err(invalid(format!("run.seconds = {}: expected 0 or a duration", c.run.seconds)));
        }
        if let Some(rig) = &c.cameras.rig {
            cameras::Rig::load(rig).map_err(|e| invalid(format!("cameras.rig: {e}")))?;
        }
        if let Some(s) = &c.session {
            if !(c.lcm.enabled && c.lcm.key_file.is_some()) {
                return Err(invalid(
                    "[session] needs [lcm] enabled = true and a key_file (its messages are signed)".into(),
                ));
            }
            if s.trials == 0 || !(s.max_seconds.is_finite() && s.max_seconds > 0.0 && s.max_seconds <= 3600.0) {
                return Err(invalid(format!(
                    "session.trials = {}, max_seconds = {}: expected at least 1 trial of (0, 3600] s",
                    s.trials, s.max_seconds
                )));
            }
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_run_config_loads_and_defaults_fill_the_rest() {
        let doc = include_str!("config.rs");
        let toml_text: String = doc
            .lines()
            .skip_while(|l| !l.starts_with("//! # run.toml"))
            .take_while(|l| !l.starts_with("//! ```"))
            .map(|l| l.trim_start_matches("//!").trim_start())
            .collect::<Vec<_>>()
            .join("\n");
        let path = std::env::temp_dir().join(format!("fh-config-doc-{}.toml", std::process::id()));
        std::fs::write(&path, toml_text).unwrap();
        let c = RunConfig::load(&path).unwrap();
        assert_eq!(c.bus.transport, Transport::Socketcan);
        assert_eq!(c.rt.fifo_priority, Some(80));
        assert_eq!(c.motion.waypoints.len(), 1);
        assert_eq!(c.driver.stale_after_ns, DriverConfig::default().stale_after_ns);
    }

    /// The shipped examples hold only keys the configs know, each of the right type (the
    /// files they name, a key or a rig, are the user's to make).
    #[test]
    fn the_example_configs_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            let text = std::fs::read_to_string(&path).unwrap();
            if name.starts_with("run") {
                toml::from_str::<RunConfig>(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
            } else if name.starts_with("emulate") {
                toml::from_str::<EmulateConfig>(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
            } else {
                continue;
            }
            seen += 1;
        }
        assert!(seen >= 4, "{seen} example configs");
    }

    #[test]
    fn bad_values_name_their_key() {
        let path = std::env::temp_dir().join(format!("fh-config-bad-{}.toml", std::process::id()));
        for (text, key) in [
            ("[bus]\nleft = \"can0\"\nright = \"can0\"\n", "bus.left and bus.right"),
            ("[rt]\nfifo_priority = 120\n", "rt.fifo_priority"),
            ("[run]\nseconds = -1\n", "run.seconds"),
            (
                "[motion]\nwaypoints = [{ at_s = 2.0, position = [0,0,0,0,0,0,0,0,0,0,0,0,0,0] }, { at_s = 1.0, position = [0,0,0,0,0,0,0,0,0,0,0,0,0,0] }]\n",
                "motion.waypoints[1]",
            ),
            ("[loop]\nrate_hz = 0\n", "rate_hz"),
            ("[policy]\ntimeout_s = -1\n", "policy.timeout_s"),
            ("[policy]\ntimeout_s = nan\n", "policy.timeout_s"),
            ("[policy]\ntimeout_s = inf\n", "policy.timeout_s"),
            ("[policy]\nreplan_steps = 80\n", "policy.replan_steps"),
            ("[policy]\nask_every_steps = 0\n", "policy.ask_every_steps"),
            ("[rt]\nspin_us = -5\n", "rt.spin_us"),
            ("[lcm]\nstate_hz = nan\n", "lcm.state_hz"),
            ("[operator]\nleader_takeover_rad = inf\n", "operator.leader_takeover_rad"),
            ("[lcm]\nenabled = true\nkey_file = \"/nonexistent/lcm.key\"\n", "lcm.key_file"),
            ("[cameras]\nrig = \"/nonexistent/rig.toml\"\n", "cameras.rig"),
            ("[cameras]\npolicy_image_size = 0\n", "cameras.policy_image_size"),
            ("[evaluation]\nstart_pose = [0,0,0,0,0,0,0,0,0,0,0,0,0,0]\n", "evaluation.start_pose needs"),
            (
                "[loop]\nmode = \"evaluation\"\n[evaluation]\nstart_pose = [0,9,0,0,0,0,0,0,0,0,0,0,0,0]\n",
                "evaluation.start_pose[1]",
            ),
            ("[evaluation]\nstart_move_s = 0\n", "evaluation.start_move_s"),
            ("[cameras]\nfirst_frame_timeout_s = nan\n", "cameras.first_frame_timeout_s"),
        ] {
            std::fs::write(&path, text).unwrap();
            let e = RunConfig::load(&path).unwrap_err().to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
    }
}
