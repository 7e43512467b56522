//! The protocol side of one emulated Piper arm: what it does with each command frame
//! and which feedback frames it sends.

use control::Arm;

use crate::protocol::units::{mm_to_um, rad_to_mdeg};
use crate::protocol::{self, CanFrame, Message, arm_status, driver_status};

/// Protocol state of one arm.
#[derive(Clone, Debug)]
pub struct ArmEmulator {
    /// Which arm.
    pub arm: Arm,
    /// Joint drives enabled (0x471).
    pub motors_enabled: [bool; 6],
    /// Gripper drive enabled (0x471 motor 7 or 0x159 control bit).
    pub gripper_enabled: bool,
    /// A 0x151 frame put the arm in CAN control.
    pub can_control: bool,
    /// `mit_mode` of the last 0x151 frame.
    pub mit_mode: u8,
    /// Joint targets, rad (None until the first target frame).
    pub targets: [Option<f64>; 6],
    /// Gripper target opening, 0..1.
    pub gripper_target: Option<f64>,
    /// Quick stop (0x150 = 1, or injected), until a resume (0x150 = 2).
    pub estop: bool,
    /// Injected collision status, until a resume.
    pub collision: bool,
    /// Extra status bits per motor (injected driver errors).
    pub injected_status: [u8; 6],
    /// Motors that stopped answering (bit k = motor k+1).
    pub silent_motors: u8,
    /// The whole arm stopped answering.
    pub silent: bool,
    /// Gripper stroke at opening 1.0, mm.
    pub gripper_stroke_mm: f64,
    /// Command frames received.
    pub frames_rx: u64,
    /// Known frames that failed to decode.
    pub malformed_rx: u64,
    /// Frames with IDs the arm does not use.
    pub unknown_rx: u64,
    /// Frames that move, enable, disable, stop or configure the arm
    /// ([`Message::commands_the_arm`]).
    pub commands_rx: u64,
    /// Firmware queries (0x4AF) received.
    pub firmware_queries: u64,
    /// A firmware query waits for its reply (sent with the next feedback).
    pub firmware_reply_due: bool,
    /// Added to what the arm reports of each joint (J1..J6, rad) and of the gripper
    /// (opening): a slipped encoder, or a joint moved beyond its limit by hand.
    pub reading_offset: [f64; 7],
}

/// The firmware text an emulated arm sends in reply to a query: the version, `S-V` and
/// the 7 bytes after it, spans two frames, as a real arm's text spans several.
pub const FIRMWARE_TEXT: &[u8; 16] = b"EMU-FW S-V1.8-5\0";

impl ArmEmulator {
    /// A powered-down arm.
    pub fn new(arm: Arm, gripper_stroke_mm: f64) -> ArmEmulator {
        ArmEmulator {
            arm,
            motors_enabled: [false; 6],
            gripper_enabled: false,
            can_control: false,
            mit_mode: 0,
            targets: [None; 6],
            gripper_target: None,
            estop: false,
            collision: false,
            injected_status: [0; 6],
            silent_motors: 0,
            silent: false,
            gripper_stroke_mm,
            frames_rx: 0,
            malformed_rx: 0,
            unknown_rx: 0,
            commands_rx: 0,
            firmware_queries: 0,
            firmware_reply_due: false,
            reading_offset: [0.0; 7],
        }
    }

    /// True when the joint follows its target.
    pub fn follows(&self, joint: usize) -> bool {
        self.motors_enabled[joint] && !self.estop && !self.collision && self.silent_motors & (1 << joint) == 0
    }

    /// Handles one frame from the host.
    pub fn on_frame(&mut self, frame: &CanFrame) {
        self.frames_rx += 1;
        let m = match protocol::decode(frame) {
            Ok(Some(m)) => m,
            Ok(None) => {
                self.unknown_rx += 1;
                return;
            }
            Err(_) => {
                self.malformed_rx += 1;
                return;
            }
        };
        if m.commands_the_arm() {
            self.commands_rx += 1;
        }
        match m {
            Message::FirmwareRead { data, len } if len >= 1 && data[0] == protocol::FIRMWARE_QUERY[0] => {
                self.firmware_queries += 1;
                self.firmware_reply_due = true;
            }
            Message::MotorEnable { motor, enable } => {
                let powered = enable && !self.estop;
                match motor {
                    protocol::ALL_MOTORS => {
                        self.motors_enabled = [powered; 6];
                        self.gripper_enabled = powered;
                    }
                    protocol::GRIPPER_MOTOR => self.gripper_enabled = powered,
                    m => self.motors_enabled[m as usize - 1] = powered,
                }
                if !enable {
                    self.targets = [None; 6];
                }
            }
            Message::ModeControl { ctrl_mode, mit_mode, .. } => {
                self.can_control = ctrl_mode == protocol::CTRL_MODE_CAN;
                self.mit_mode = mit_mode;
            }
            Message::MotionControl { emergency_stop, .. } => match emergency_stop {
                0x01 => self.estop = true,
                0x02 => {
                    // Resume powers the arm down; it takes a new enable sequence.
                    self.estop = false;
                    self.collision = false;
                    self.motors_enabled = [false; 6];
                    self.gripper_enabled = false;
                    self.targets = [None; 6];
                }
                _ => {}
            },
            Message::JointTarget { pair, mdeg } if self.can_control && self.mit_mode != protocol::MIT_MODE_MIT => {
                for (k, v) in mdeg.iter().enumerate() {
                    self.targets[2 * pair as usize + k] = Some(protocol::units::mdeg_to_rad(*v));
                }
            }
            Message::Mit { joint, raw } if self.can_control && self.mit_mode == protocol::MIT_MODE_MIT => {
                // The twin's servo tracks the position; the MIT gains are not emulated.
                self.targets[joint as usize - 1] = Some(raw.to_command().position);
            }
            Message::GripperTarget { stroke_um, control, .. } if self.can_control => {
                self.gripper_enabled = control & 0x01 != 0 && !self.estop;
                self.gripper_target = Some((stroke_um as f64 * 1e-3 / self.gripper_stroke_mm).clamp(0.0, 1.0));
            }
            _ => {} // feedback frames on the bus, or a target in the other mode
        }
    }

    /// The 10 fast feedback frames (joints, gripper, high-speed motor feedback) from the
    /// measured state: `q` J1..J6 rad and the gripper opening, `dq` rad/s, `effort` N*m.
    pub fn fast_frames(&self, measured: &[f64], dq: &[f64], effort: &[f64]) -> heapless::Vec<CanFrame, 10> {
        let mut out = heapless::Vec::new();
        if self.silent {
            return out;
        }
        let q: [f64; 7] = std::array::from_fn(|k| measured[k] + self.reading_offset[k]);
        for pair in 0..3u8 {
            let p = pair as usize;
            let m = Message::JointFeedback { pair, mdeg: [rad_to_mdeg(q[2 * p]), rad_to_mdeg(q[2 * p + 1])] };
            let _ = out.push(m.encode());
        }
        let gripper_status =
            driver_status::STALL_OR_HOMED | if self.gripper_enabled { driver_status::ENABLED } else { 0 };
        let _ = out.push(
            Message::GripperFeedback {
                stroke_um: mm_to_um(q[6] * self.gripper_stroke_mm),
                torque_mnm: (effort[6] * 1000.0).round().clamp(-32768.0, 32767.0) as i16,
                status: gripper_status,
            }
            .encode(),
        );
        for k in 0..6 {
            if self.silent_motors & (1 << k) != 0 {
                continue;
            }
            let current = effort[k] / protocol::units::TORQUE_CONSTANT_NM_PER_A[k];
            let _ = out.push(
                Message::MotorHighSpeed {
                    motor: k as u8 + 1,
                    speed_mrad_s: (dq[k] * 1000.0).round().clamp(-32768.0, 32767.0) as i16,
                    current_ma: (current * 1000.0).round().clamp(-32768.0, 32767.0) as i16,
                    position: rad_to_mdeg(q[k]),
                }
                .encode(),
            );
        }
        out
    }

    /// The reply to a firmware query, once: [`FIRMWARE_TEXT`] in 8-byte pieces (none
    /// from a silent arm).
    pub fn firmware_frames(&mut self) -> heapless::Vec<CanFrame, 2> {
        let mut out = heapless::Vec::new();
        if !std::mem::take(&mut self.firmware_reply_due) || self.silent {
            return out;
        }
        for piece in FIRMWARE_TEXT.chunks(8) {
            let _ = out.push(CanFrame::new(protocol::id::FIRMWARE_READ, piece));
        }
        out
    }

    /// The 7 slow frames: arm status and low-speed motor feedback.
    pub fn slow_frames(&self) -> heapless::Vec<CanFrame, 7> {
        let mut out = heapless::Vec::new();
        if self.silent {
            return out;
        }
        let comm_bits = (self.silent_motors as u16 & 0x3F) << 8;
        let status = if self.estop {
            arm_status::EMERGENCY_STOP
        } else if self.collision {
            arm_status::COLLISION
        } else if comm_bits != 0 {
            arm_status::JOINT_COMM_ERROR
        } else {
            arm_status::NORMAL
        };
        let _ = out.push(
            Message::ArmStatus {
                ctrl_mode: if self.can_control { protocol::CTRL_MODE_CAN } else { 0 },
                arm_status: status,
                mode_feed: protocol::MOVE_MODE_JOINT,
                teach_status: 0,
                motion_status: 0,
                trajectory_num: 0,
                err_code: comm_bits,
            }
            .encode(),
        );
        for k in 0..6 {
            if self.silent_motors & (1 << k) != 0 {
                continue;
            }
            let enabled = if self.motors_enabled[k] { driver_status::ENABLED } else { 0 };
            let _ = out.push(
                Message::MotorLowSpeed {
                    motor: k as u8 + 1,
                    voltage_dv: 240,
                    driver_temp_c: 35,
                    motor_temp_c: 32,
                    status: enabled | self.injected_status[k],
                    bus_current_ma: 800,
                }
                .encode(),
            );
        }
        out
    }
}
