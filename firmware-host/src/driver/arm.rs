//! One Piper arm on its bus: feedback in, commands out, bus health and bounded reopening.

use control::{Arm, FaultSet};

use super::feedback::ArmFeedback;
use super::{CommandMode, DriverConfig, DriverEvent};
use crate::can::{BusError, BusHealth, CanBus, Incoming};
use crate::protocol::units::{mm_to_um, nm_to_gripper_effort, rad_to_mdeg};
use crate::protocol::{self, Message, MitCommand};

/// Frames handled per poll at most, so one poll stays bounded in time (a bus carries
/// ~9000 frames/s; at 500 Hz that is ~18 per tick).
pub const MAX_FRAMES_PER_POLL: usize = 512;

/// Counters of one arm's bus (monotonic).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct BusCounters {
    /// Data frames received.
    pub rx_frames: u64,
    /// Data frames sent.
    pub tx_frames: u64,
    /// Frames with an ID this protocol does not use (ignored).
    pub unknown_ids: u64,
    /// Known frames that failed to decode (ignored).
    pub malformed: u64,
    /// Sends refused because the transmit queue was full.
    pub tx_full: u64,
    /// Sends nobody acknowledged.
    pub tx_no_ack: u64,
    /// Other send or receive errors.
    pub io_errors: u64,
    /// Error frames received.
    pub error_frames: u64,
    /// Times the bus was reopened.
    pub reopens: u32,
}

/// One arm of the station.
pub struct PiperArm<B: CanBus> {
    pub(crate) arm: Arm,
    pub(crate) bus: B,
    pub(crate) feedback: ArmFeedback,
    pub(crate) health: BusHealth,
    pub(crate) counters: BusCounters,
    /// E-stop and collision, latched until [`PiperArm::acknowledge`].
    pub(crate) latched: FaultSet,
    /// Reopen attempts are exhausted: the bus stays down.
    pub(crate) bus_lost: bool,
    pub(crate) enable_requested_at: Option<u64>,
    pub(crate) enabled: bool,
}

impl<B: CanBus> PiperArm<B> {
    /// An arm on `bus`.
    pub fn new(arm: Arm, bus: B) -> PiperArm<B> {
        PiperArm {
            arm,
            bus,
            feedback: ArmFeedback::default(),
            health: BusHealth::Active,
            counters: BusCounters::default(),
            latched: FaultSet::NONE,
            bus_lost: false,
            enable_requested_at: None,
            enabled: false,
        }
    }

    /// Latest feedback.
    pub fn feedback(&self) -> &ArmFeedback {
        &self.feedback
    }

    /// Bus counters.
    pub fn counters(&self) -> BusCounters {
        self.counters
    }

    /// The bus's name.
    pub fn bus_name(&self) -> &str {
        self.bus.name()
    }

    /// Clears the latched e-stop / collision once a person has checked the arm. Returns
    /// false (and clears nothing) while the arm still reports it.
    pub fn acknowledge(&mut self) -> bool {
        if self.feedback.reported_faults().0 & (FaultSet::ARM_ESTOP.0 | FaultSet::COLLISION.0) != 0 {
            return false;
        }
        self.latched = FaultSet::NONE;
        true
    }

    pub(crate) fn count_send(&mut self, r: Result<(), BusError>) {
        match r {
            Ok(()) => self.counters.tx_frames += 1,
            Err(BusError::TxFull(_)) => self.counters.tx_full += 1,
            Err(BusError::NoAck(_)) => self.counters.tx_no_ack += 1,
            Err(_) => self.counters.io_errors += 1,
        }
    }

    fn send(&mut self, m: Message) {
        let r = self.bus.send(&m.encode());
        self.count_send(r);
    }

    /// Transmits the frames queued this tick.
    pub fn flush(&mut self) {
        if let Err(e) = self.bus.flush() {
            self.count_send(Err(e));
            self.counters.tx_frames = self.counters.tx_frames.saturating_sub(1);
        }
    }

    /// Reads every waiting frame (at most [`MAX_FRAMES_PER_POLL`]) stamped `now_ns`.
    pub fn poll(&mut self, now_ns: u64, cfg: &DriverConfig, events: &mut impl FnMut(DriverEvent)) {
        for _ in 0..MAX_FRAMES_PER_POLL {
            match self.bus.try_recv() {
                Ok(Some(Incoming::Data(frame))) => {
                    self.counters.rx_frames += 1;
                    match protocol::decode(&frame) {
                        Ok(Some(m)) => self.feedback.apply(&m, now_ns),
                        Ok(None) => self.counters.unknown_ids += 1,
                        Err(_) => self.counters.malformed += 1,
                    }
                }
                Ok(Some(Incoming::Error(report))) => {
                    self.counters.error_frames += 1;
                    if let Some(h) = report.health()
                        && h != self.health
                    {
                        self.health = h;
                        events(DriverEvent::BusHealth { arm: self.arm, health: h });
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.counters.io_errors += 1;
                    break;
                }
            }
        }
        let reported = self.feedback.reported_faults();
        self.latched = self.latched.union(FaultSet(reported.0 & (FaultSet::ARM_ESTOP.0 | FaultSet::COLLISION.0)));
        if self.health == BusHealth::Off && !self.bus_lost {
            self.try_reopen(cfg, events);
        }
    }

    fn try_reopen(&mut self, cfg: &DriverConfig, events: &mut impl FnMut(DriverEvent)) {
        if self.counters.reopens >= cfg.max_bus_reopens {
            self.bus_lost = true;
            events(DriverEvent::BusLost { arm: self.arm, reopens: self.counters.reopens });
            return;
        }
        self.counters.reopens += 1;
        let attempt = self.counters.reopens;
        match self.bus.reopen() {
            Ok(()) => {
                self.health = BusHealth::Active;
                events(DriverEvent::BusReopened { arm: self.arm, attempt, reason: "bus-off" });
            }
            Err(_) => events(DriverEvent::BusReopenFailed { arm: self.arm, attempt }),
        }
    }

    /// Faults at `now_ns`: the arm's reports, latched e-stop / collision, stale feedback,
    /// bus state and an enable that was not confirmed in time.
    pub fn faults(&self, now_ns: u64, cfg: &DriverConfig) -> FaultSet {
        let fb = &self.feedback;
        let mut f = fb.reported_faults().union(self.latched);
        let stale = |t: u64| t == 0 || now_ns.saturating_sub(t) > cfg.stale_after_ns;
        let slow_stale = |t: u64| t == 0 || now_ns.saturating_sub(t) > cfg.status_stale_after_ns;
        let fast_stale = fb.joints_at.iter().chain(&fb.high_speed_at).any(|t| stale(*t)) || stale(fb.gripper_at);
        let status_stale = slow_stale(fb.status_at) || fb.low_speed_at.iter().any(|t| slow_stale(*t));
        if fast_stale || status_stale || self.health >= BusHealth::Passive || self.bus_lost {
            f = f.union(FaultSet::COMMUNICATION);
        }
        if let Some(at) = self.enable_requested_at
            && now_ns.saturating_sub(at) > cfg.enable_timeout_ns
            && !fb.all_enabled()
        {
            f = f.union(FaultSet::NOT_ENABLED);
        }
        f
    }

    /// Sends the mode frame and the enable frames (joints and gripper); confirmation
    /// arrives in the low-speed and gripper feedback.
    pub fn send_enable(&mut self, now_ns: u64, cfg: &DriverConfig) {
        self.send_mode(cfg);
        self.send(Message::MotorEnable { motor: protocol::ALL_MOTORS, enable: true });
        self.send(Message::MotorEnable { motor: protocol::GRIPPER_MOTOR, enable: true });
        self.flush();
        self.enabled = true;
        self.enable_requested_at.get_or_insert(now_ns);
    }

    /// The 0x151 mode frame of the configured command mode.
    pub fn send_mode(&mut self, cfg: &DriverConfig) {
        let (move_mode, mit_mode) = match cfg.command_mode {
            CommandMode::JointPosition => (protocol::MOVE_MODE_JOINT, protocol::MIT_MODE_POSITION_VELOCITY),
            CommandMode::Mit => (protocol::MOVE_MODE_JOINT, protocol::MIT_MODE_MIT),
        };
        self.send(Message::ModeControl {
            ctrl_mode: protocol::CTRL_MODE_CAN,
            move_mode,
            speed_percent: cfg.speed_percent,
            mit_mode,
            residence_time: 0,
            installation: 0,
        });
    }

    /// Disables joints and gripper.
    pub fn send_disable(&mut self) {
        self.send(Message::MotorEnable { motor: protocol::ALL_MOTORS, enable: false });
        self.send(Message::MotorEnable { motor: protocol::GRIPPER_MOTOR, enable: false });
        self.flush();
        self.enabled = false;
        self.enable_requested_at = None;
    }

    /// Sends one arm command: six joint targets (rad) and the gripper opening (0..1),
    /// with optional per-joint gains for MIT mode.
    pub fn send_command(&mut self, q: &[f64], gains: Option<([f64; 6], [f64; 6])>, cfg: &DriverConfig) {
        match cfg.command_mode {
            CommandMode::JointPosition => {
                for pair in 0..3u8 {
                    let p = pair as usize;
                    let mdeg = [rad_to_mdeg(q[2 * p]), rad_to_mdeg(q[2 * p + 1])];
                    self.send(Message::JointTarget { pair, mdeg });
                }
            }
            CommandMode::Mit => {
                for j in 0..6 {
                    let (kp, kd) = gains.map_or((cfg.mit_kp[j], cfg.mit_kd[j]), |(kp, kd)| (kp[j], kd[j]));
                    let raw = MitCommand { position: q[j], velocity: 0.0, kp, kd, torque: 0.0 }.to_raw();
                    self.send(Message::Mit { joint: j as u8 + 1, raw });
                }
            }
        }
        let opening = q[6].clamp(0.0, 1.0);
        self.send(Message::GripperTarget {
            stroke_um: mm_to_um(opening * cfg.gripper_stroke_mm),
            effort_mnm: nm_to_gripper_effort(cfg.gripper_effort_nm),
            control: if self.enabled { 0x01 } else { 0x00 },
            set_zero: 0,
        });
        self.flush();
    }
}
