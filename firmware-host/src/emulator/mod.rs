//! The motor emulator: both Piper arms on their emulated buses, answering frame for
//! frame as the real arms do and moving like the twin.
//!
//! Each [`Emulator::step`] is one physics step of the twin (2 ms): it reads the host's
//! frames ([`ArmEmulator::on_frame`]), commands the twin with the targets of enabled
//! joints (a disabled or stopped joint holds where it was: the twin has no per-arm
//! power-down), steps the twin, and sends feedback at the arm's rates: joints, gripper
//! and high-speed motor frames at `feedback_hz` (250 Hz: 10 frames), arm status and
//! low-speed motor frames at `status_hz` (50 Hz: 7 frames), ~2850 frames/s per arm.
//! `firmware-host emulate` paces steps by the wall clock; tests call `step` in lockstep
//! with the driver, so the twin steps with the emulator's clock either way.
//!
//! Faults ([`faults`]) act on what the host sees: feedback frames dropped or delayed,
//! garbage frames, error frames for bus-off and error-passive, status bits, silent
//! motors or arms, quick stop and collision.

mod arm;
pub mod cameras;
pub mod faults;
pub mod lockstep;
pub mod session;

pub use arm::ArmEmulator;
pub use faults::{Fault, ScheduledFault, Side};

use std::collections::VecDeque;
use std::os::unix::net::UnixDatagram;
use std::path::Path;

use control::{Arm, JointCommand, JointVector, Robot};
use sim_twin::Twin;

use crate::can::emulated::{EmulatedBus, Side as BusSide};
use crate::can::{CanBus, ErrorReport, Incoming};
use crate::protocol::CanFrame;

/// Emulator settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulatorSettings {
    /// Fast feedback rate (joints, gripper, high-speed motor frames), Hz.
    pub feedback_hz: f64,
    /// Slow feedback rate (arm status, low-speed motor frames), Hz.
    pub status_hz: f64,
    /// Gripper stroke at opening 1.0, mm.
    pub gripper_stroke_mm: f64,
    /// Seed of the fault randomness (drops, garbage).
    pub fault_seed: u64,
    /// Faults at scheduled times.
    pub faults: Vec<ScheduledFault>,
    /// Leader arms on the followers' buses (as on a Cobot Magic station): their poses
    /// over time; each sends its joint and gripper control frames at `leader_hz`.
    pub leaders: Vec<LeaderWaypoint>,
    /// Control-frame rate of the leader arms, Hz.
    pub leader_hz: f64,
}

/// Where a leader arm is at a time (smoothstep between waypoints; held after the last).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaderWaypoint {
    /// Emulator time, s.
    pub at_s: f64,
    /// Which arm's leader.
    pub arm: Side,
    /// J1..J6 rad, then the gripper opening 0..1.
    pub position: [f64; 7],
}

impl Default for EmulatorSettings {
    fn default() -> Self {
        EmulatorSettings {
            feedback_hz: 250.0,
            status_hz: 50.0,
            gripper_stroke_mm: 70.0,
            fault_seed: 0,
            faults: Vec::new(),
            leaders: Vec::new(),
            leader_hz: 200.0,
        }
    }
}

/// Counters of one emulator run.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct EmulatorStats {
    /// Physics steps.
    pub steps: u64,
    /// Feedback frames sent per bus (left, right).
    pub feedback_sent: [u64; 2],
    /// Feedback frames dropped by injection.
    pub dropped: [u64; 2],
    /// Feedback frames delayed by injection.
    pub delayed: [u64; 2],
    /// Garbage frames sent.
    pub garbage: [u64; 2],
    /// Sends the host did not receive (no host endpoint, or its queue full).
    pub unacknowledged: [u64; 2],
    /// Faults applied.
    pub faults_applied: u64,
    /// Run-time fault commands that did not parse.
    pub bad_commands: u64,
    /// Times an arm's joint drives went from all powered to not (left, right).
    pub disables: [u64; 2],
    /// The fastest joint of the arm when its drives were last powered down, rad/s (an
    /// arm disabled while moving would fall, so a controlled stop comes first).
    pub speed_at_disable: [f64; 2],
    /// Whether each arm's joint drives were all powered when the emulator stopped.
    pub enabled_at_end: [bool; 2],
    /// Physics steps at which some joint target the host had sent lay beyond the arm
    /// model's joint range (by more than [`TARGET_RANGE_SLACK_RAD`]), per arm.
    pub targets_beyond_range: [u64; 2],
    /// How far the worst such target lay beyond its range, rad, per arm.
    pub worst_beyond_range_rad: [f64; 2],
    /// Frames received that move, enable, disable, stop or configure the arm, per arm
    /// ([`crate::protocol::Message::commands_the_arm`]; `firmware-host probe` sends none).
    pub commands_rx: [u64; 2],
    /// Firmware queries received, per arm.
    pub firmware_queries: [u64; 2],
}

/// Slack of the range check on joint targets, rad (the protocol's 0.001 degree steps).
pub const TARGET_RANGE_SLACK_RAD: f64 = 1e-4;

/// The control frames a leader arm in teaching mode sends for its follower.
fn leader_frames(q: &[f64; 7], stroke_mm: f64) -> [CanFrame; 4] {
    use crate::protocol::Message;
    use crate::protocol::units::{mm_to_um, rad_to_mdeg};
    let pair = |p: usize| {
        Message::JointTarget { pair: p as u8, mdeg: [rad_to_mdeg(q[2 * p]), rad_to_mdeg(q[2 * p + 1])] }.encode()
    };
    let gripper =
        Message::GripperTarget { stroke_um: mm_to_um(q[6] * stroke_mm), effort_mnm: 1000, control: 0x01, set_zero: 0 };
    [pair(0), pair(1), pair(2), gripper.encode()]
}

/// splitmix64: small, seeded, deterministic.
/// SplitMix64, seeded: the emulator's frame drops and garbage, and the soak's schedule
/// (neither may depend on a crate's stream changing between versions).
#[derive(Clone, Debug)]
pub struct Rng(pub u64);

impl Rng {
    /// The next 64 bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform index below `n` (> 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// Both arms, their buses and the twin.
pub struct Emulator {
    twin: Twin,
    arms: [ArmEmulator; 2],
    buses: [EmulatedBus; 2],
    settings: EmulatorSettings,
    time_ns: u64,
    step_ns: u64,
    next_fast_ns: u64,
    next_slow_ns: u64,
    targets: JointVector,
    drop_probability: f64,
    delay_ns: u64,
    garbage_per_s: f64,
    garbage_due: f64,
    rng: Rng,
    delayed: VecDeque<(u64, usize, CanFrame)>,
    bus_off_until: [Option<u64>; 2],
    schedule: Vec<ScheduledFault>,
    next_fault: usize,
    control: Option<UnixDatagram>,
    stats: EmulatorStats,
    next_leader_ns: u64,
    /// Cameras that send no frames (bit k: the rig's camera k).
    silent_cameras: u32,
}

impl Emulator {
    /// Emulates both arms on the device side of buses `names` (left, right) in `dir`,
    /// moving `twin`. With `control_socket`, run-time fault commands are read from
    /// `dir/emulator.ctl`.
    pub fn new(
        mut twin: Twin,
        dir: &Path,
        names: [&str; 2],
        settings: EmulatorSettings,
        control_socket: bool,
    ) -> Result<Emulator, crate::can::BusError> {
        let buses =
            [EmulatedBus::open(dir, names[0], BusSide::Device)?, EmulatedBus::open(dir, names[1], BusSide::Device)?];
        let _ = twin.enable();
        let targets = twin.read_state().map(|s| s.position).unwrap_or_default();
        let control = if control_socket {
            let path = dir.join("emulator.ctl");
            let _ = std::fs::remove_file(&path);
            let open = |cause| crate::can::BusError::Open { name: path.display().to_string(), cause };
            let s = UnixDatagram::bind(&path).map_err(open)?;
            s.set_nonblocking(true).map_err(open)?;
            Some(s)
        } else {
            None
        };
        let mut schedule = settings.faults.clone();
        schedule.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        let step_ns = (sim_twin::twin::PHYSICS_DT_S * 1e9).round() as u64;
        let stroke = settings.gripper_stroke_mm;
        Ok(Emulator {
            twin,
            arms: [ArmEmulator::new(Arm::Left, stroke), ArmEmulator::new(Arm::Right, stroke)],
            buses,
            rng: Rng(settings.fault_seed),
            settings,
            time_ns: 0,
            step_ns,
            next_fast_ns: 0,
            next_slow_ns: 0,
            targets,
            drop_probability: 0.0,
            delay_ns: 0,
            garbage_per_s: 0.0,
            garbage_due: 0.0,
            delayed: VecDeque::new(),
            bus_off_until: [None; 2],
            schedule,
            next_fault: 0,
            control,
            stats: EmulatorStats::default(),
            next_leader_ns: 0,
            silent_cameras: 0,
        })
    }

    /// The twin (for tests and training tools: object poses, success).
    pub fn twin(&self) -> &Twin {
        &self.twin
    }

    /// One arm's protocol state.
    pub fn arm(&self, side: Side) -> &ArmEmulator {
        &self.arms[side.index()]
    }

    /// One arm's protocol state, to change (tests: a person resets the arm's e-stop).
    pub fn arm_mut(&mut self, side: Side) -> &mut ArmEmulator {
        &mut self.arms[side.index()]
    }

    /// Counters.
    pub fn stats(&self) -> EmulatorStats {
        let mut s = self.stats;
        s.enabled_at_end = std::array::from_fn(|i| self.arms[i].motors_enabled.iter().all(|e| *e));
        s.commands_rx = std::array::from_fn(|i| self.arms[i].commands_rx);
        s.firmware_queries = std::array::from_fn(|i| self.arms[i].firmware_queries);
        s
    }

    /// Counts the step if a joint target the host sent lies beyond the arm model's range:
    /// an independent check of the robot process's limits, on what reached the bus.
    fn check_target_ranges(&mut self) {
        let ranges = self.twin.station().model.joint_ranges();
        for (i, arm) in self.arms.iter().enumerate() {
            let beyond = arm
                .targets
                .iter()
                .zip(ranges)
                .filter_map(|(t, (lo, hi))| t.map(|t| (lo - t).max(t - hi)))
                .fold(0.0, f64::max);
            if beyond > TARGET_RANGE_SLACK_RAD {
                self.stats.targets_beyond_range[i] += 1;
                self.stats.worst_beyond_range_rad[i] = self.stats.worst_beyond_range_rad[i].max(beyond);
            }
        }
    }

    /// The fastest joint of arm `i` (0 left, 1 right) now, rad/s.
    fn arm_speed(&self, i: usize) -> f64 {
        let v = self.twin.measured_state().velocity;
        let o = self.arms[i].arm.offset();
        (o..o + 6).map(|j| v[j].abs()).fold(0.0, f64::max)
    }

    /// Emulator time, ns.
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// Physics step, ns.
    pub fn step_ns(&self) -> u64 {
        self.step_ns
    }

    /// Applies one fault now.
    pub fn inject(&mut self, fault: Fault) {
        self.stats.faults_applied += 1;
        match fault {
            Fault::BusOff { arm, off_ms } => {
                let i = arm.index();
                let _ = self.buses[i].send_error(ErrorReport::BUS_OFF);
                self.bus_off_until[i] = Some(self.time_ns + (off_ms.max(0.0) * 1e6) as u64);
            }
            Fault::ErrorPassive { arm } => {
                let _ = self.buses[arm.index()].send_error(ErrorReport::PASSIVE);
            }
            Fault::Estop { arm } => self.arms[arm.index()].estop = true,
            Fault::Collision { arm } => self.arms[arm.index()].collision = true,
            Fault::MotorError { arm, motor, bits } => {
                self.arms[arm.index()].injected_status[(motor.clamp(1, 6) - 1) as usize] |= bits;
            }
            Fault::SilentMotor { arm, motor } => self.arms[arm.index()].silent_motors |= 1 << (motor.clamp(1, 6) - 1),
            Fault::SilentArm { arm } => self.arms[arm.index()].silent = true,
            Fault::JointOffset { arm, joint, rad } => {
                self.arms[arm.index()].reading_offset[usize::from(joint.clamp(1, 7) - 1)] = rad
            }
            Fault::DriveOff { arm, motor } => {
                self.arms[arm.index()].motors_enabled[(motor.clamp(1, 6) - 1) as usize] = false
            }
            Fault::Drop { probability } => self.drop_probability = probability.clamp(0.0, 1.0),
            Fault::Delay { ms } => self.delay_ns = (ms.max(0.0) * 1e6) as u64,
            Fault::Garbage { per_s } => self.garbage_per_s = per_s.max(0.0),
            Fault::CameraSilent { camera } => self.silent_cameras |= 1 << camera,
            Fault::CameraRecover { camera } => self.silent_cameras &= !(1u32 << camera),
            Fault::Recover { arm } => {
                let i = arm.index();
                let a = &mut self.arms[i];
                a.injected_status = [0; 6];
                a.reading_offset = [0.0; 7];
                a.silent_motors = 0;
                a.silent = false;
                self.bus_off_until[i] = None;
                let _ = self.buses[i].send_error(ErrorReport::RESTARTED);
            }
        }
    }

    fn take_commands(&mut self) {
        let mut buf = [0u8; 256];
        let mut commands = Vec::new();
        if let Some(control) = &self.control {
            while let Ok(n) = control.recv(&mut buf) {
                commands.push(String::from_utf8_lossy(&buf[..n]).into_owned());
            }
        }
        for c in commands {
            match faults::parse_command(&c) {
                Ok(f) => self.inject(f),
                Err(_) => self.stats.bad_commands += 1,
            }
        }
        while let Some(f) = self.schedule.get(self.next_fault).copied() {
            if (f.at_s * 1e9) as u64 > self.time_ns {
                break;
            }
            self.next_fault += 1;
            self.inject(f.fault);
        }
    }

    fn send_feedback(&mut self, i: usize, frame: CanFrame) {
        if self.drop_probability > 0.0 && self.rng.unit() < self.drop_probability {
            self.stats.dropped[i] += 1;
            return;
        }
        if self.delay_ns > 0 {
            self.stats.delayed[i] += 1;
            self.delayed.push_back((self.time_ns + self.delay_ns, i, frame));
            return;
        }
        self.transmit(i, &frame);
    }

    fn transmit(&mut self, i: usize, frame: &CanFrame) {
        if self.bus_off_until[i].is_some() {
            return;
        }
        match self.buses[i].send(frame) {
            Ok(()) => self.stats.feedback_sent[i] += 1,
            Err(_) => self.stats.unacknowledged[i] += 1,
        }
    }

    fn garbage_frame(&mut self) -> CanFrame {
        let r = self.rng.next_u64();
        let bytes = r.to_be_bytes();
        match r % 4 {
            0 => CanFrame::new(0x300 + (r >> 8) as u16 % 0x100, &bytes), // unknown ID
            1 => CanFrame::new(crate::protocol::id::JOINT_FEEDBACK_12, &bytes[..3]), // truncated
            2 => CanFrame::new(crate::protocol::id::ARM_STATUS, &bytes[..5]),
            _ => CanFrame::new(crate::protocol::id::MOTOR_ENABLE, &[0x09, 0x07]), // impossible motor
        }
    }

    /// One physics step: frames in, twin step, feedback out.
    pub fn step(&mut self) {
        self.take_commands();
        for i in 0..2 {
            if let Some(until) = self.bus_off_until[i]
                && self.time_ns >= until
            {
                self.bus_off_until[i] = None;
                let _ = self.buses[i].send_error(ErrorReport::RESTARTED);
            }
            for _ in 0..4096 {
                match self.buses[i].try_recv() {
                    Ok(Some(Incoming::Data(f))) => {
                        // Nothing gets through a bus that is off.
                        if self.bus_off_until[i].is_none() {
                            let was = self.arms[i].motors_enabled.iter().all(|e| *e);
                            self.arms[i].on_frame(&f);
                            if was && !self.arms[i].motors_enabled.iter().all(|e| *e) {
                                self.stats.disables[i] += 1;
                                self.stats.speed_at_disable[i] = self.arm_speed(i);
                            }
                        }
                    }
                    Ok(Some(Incoming::Error(_))) => {}
                    Ok(None) | Err(_) => break,
                }
            }
        }
        self.check_target_ranges();
        let measured = self.twin.read_state().map(|s| s.position).unwrap_or(self.targets);
        for a in &self.arms {
            let o = a.arm.offset();
            for j in 0..6 {
                if a.follows(j) {
                    if let Some(t) = a.targets[j] {
                        self.targets[o + j] = t;
                    }
                } else if !a.motors_enabled[j] {
                    // Unpowered: hold where the joint is.
                    self.targets[o + j] = measured[o + j];
                }
            }
            if a.gripper_enabled
                && !a.estop
                && let Some(g) = a.gripper_target
            {
                self.targets[o + 6] = g;
            }
        }
        let _ = self.twin.write_command(&JointCommand::position(self.targets));
        self.twin.step();
        self.time_ns += self.step_ns;
        self.stats.steps += 1;

        let fast = self.time_ns >= self.next_fast_ns;
        let slow = self.time_ns >= self.next_slow_ns;
        if fast || slow {
            let s = self.twin.read_state().unwrap_or_default();
            for i in 0..2 {
                let o = self.arms[i].arm.offset();
                let frames: heapless::Vec<CanFrame, 17> = {
                    let a = &self.arms[i];
                    let mut v = heapless::Vec::new();
                    if fast {
                        let f = a.fast_frames(&s.position.0[o..o + 7], &s.velocity.0[o..o + 7], &s.effort.0[o..o + 7]);
                        v.extend(f);
                    }
                    if slow {
                        v.extend(a.slow_frames());
                    }
                    v
                };
                let reply = self.arms[i].firmware_frames();
                for f in frames.into_iter().chain(reply) {
                    self.send_feedback(i, f);
                }
            }
            if fast {
                self.next_fast_ns += (1e9 / self.settings.feedback_hz.max(1.0)) as u64;
            }
            if slow {
                self.next_slow_ns += (1e9 / self.settings.status_hz.max(1.0)) as u64;
            }
        }
        self.flush_delayed();
        if !self.settings.leaders.is_empty() && self.time_ns >= self.next_leader_ns {
            self.next_leader_ns += (1e9 / self.settings.leader_hz.max(1.0)) as u64;
            for side in [Side::Left, Side::Right] {
                if let Some(q) = self.leader_pose(side) {
                    for f in leader_frames(&q, self.settings.gripper_stroke_mm) {
                        self.transmit(side.index(), &f);
                    }
                }
            }
        }
        if self.garbage_per_s > 0.0 {
            self.garbage_due += self.garbage_per_s * self.step_ns as f64 * 1e-9;
            while self.garbage_due >= 1.0 {
                self.garbage_due -= 1.0;
                for i in 0..2 {
                    let g = self.garbage_frame();
                    self.stats.garbage[i] += 1;
                    self.transmit(i, &g);
                }
            }
        }
        for i in 0..2 {
            if self.bus_off_until[i].is_none() && self.buses[i].flush().is_err() {
                self.stats.unacknowledged[i] += 1;
            }
        }
    }

    fn flush_delayed(&mut self) {
        while let Some(&(due, i, frame)) = self.delayed.front() {
            if due > self.time_ns {
                break;
            }
            self.delayed.pop_front();
            self.transmit(i, &frame);
        }
    }

    fn leader_pose(&self, side: Side) -> Option<[f64; 7]> {
        let t = self.time_ns as f64 * 1e-9;
        let mut points = self.settings.leaders.iter().filter(|w| w.arm == side);
        let mut prev = points.next()?;
        if t <= prev.at_s {
            return Some(prev.position);
        }
        for w in points {
            if t < w.at_s {
                let a = ((t - prev.at_s) / (w.at_s - prev.at_s)).clamp(0.0, 1.0);
                let s = a * a * (3.0 - 2.0 * a);
                return Some(std::array::from_fn(|j| prev.position[j] + s * (w.position[j] - prev.position[j])));
            }
            prev = w;
        }
        Some(prev.position)
    }

    /// Steps in real time (absolute deadlines, one step per 2 ms) until `stop` is set or
    /// `seconds` of emulator time passed. Returns the steps that were late by more than
    /// one period.
    pub fn run_realtime(&mut self, stop: &std::sync::atomic::AtomicBool, seconds: Option<f64>) -> u64 {
        self.run_realtime_with(stop, seconds, |_, _, _| {})
    }

    /// Cameras that send no frames now (bit k: the rig's camera k; `camera_silent`).
    pub fn silent_cameras(&self) -> u32 {
        self.silent_cameras
    }

    /// As [`Self::run_realtime`], calling `after_step` with the twin, the emulator time
    /// (ns) and the silent cameras' mask after every step (the emulated cameras render
    /// there; an emulated session resets the scene there).
    pub fn run_realtime_with(
        &mut self,
        stop: &std::sync::atomic::AtomicBool,
        seconds: Option<f64>,
        mut after_step: impl FnMut(&mut Twin, u64, u32),
    ) -> u64 {
        let t0 = std::time::Instant::now();
        let mut late = 0;
        let end_ns = seconds.map(|s| (s * 1e9) as u64);
        while !stop.load(std::sync::atomic::Ordering::Relaxed) && end_ns.is_none_or(|e| self.time_ns < e) {
            self.step();
            after_step(&mut self.twin, self.time_ns, self.silent_cameras);
            let deadline = t0 + std::time::Duration::from_nanos(self.time_ns);
            let now = std::time::Instant::now();
            match deadline.checked_duration_since(now) {
                Some(wait) => std::thread::sleep(wait),
                None if now.duration_since(deadline).as_nanos() as u64 > self.step_ns => late += 1,
                None => {}
            }
        }
        late
    }
}
