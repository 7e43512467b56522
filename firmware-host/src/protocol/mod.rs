//! Piper protocol v2 (AgileX `piper_sdk`): the frames of one arm's bus, in exact units.
//!
//! Every known ID decodes into a [`Message`] and every message encodes back into the
//! same bytes. An unknown ID decodes to `Ok(None)` (the caller counts it); a known ID
//! with a short payload, an impossible field value or a bad MIT CRC is a
//! [`DecodeError`]. Nothing here panics on any input (fuzzed in the tests).

mod frame;
pub mod mit;
pub mod units;

pub use frame::CanFrame;
pub use mit::{MitCommand, MitRaw};

use units::{be_i16, be_i32, be_u16};

/// CAN IDs.
pub mod id {
    /// Arm status feedback.
    pub const ARM_STATUS: u16 = 0x2A1;
    /// Joint feedback J1/J2 (then J3/J4 at +1, J5/J6 at +2).
    pub const JOINT_FEEDBACK_12: u16 = 0x2A5;
    /// Gripper feedback.
    pub const GRIPPER_FEEDBACK: u16 = 0x2A8;
    /// High-speed motor feedback, motor 1 (motors 2..6 follow).
    pub const MOTOR_HIGH_SPEED_1: u16 = 0x251;
    /// Low-speed motor feedback, motor 1 (motors 2..6 follow).
    pub const MOTOR_LOW_SPEED_1: u16 = 0x261;
    /// Motion control 1: quick stop / resume.
    pub const MOTION_CONTROL: u16 = 0x150;
    /// Motion control 2: control and move mode.
    pub const MODE_CONTROL: u16 = 0x151;
    /// Joint targets J1/J2 (then J3/J4 at +1, J5/J6 at +2).
    pub const JOINT_TARGET_12: u16 = 0x155;
    /// Gripper command.
    pub const GRIPPER_TARGET: u16 = 0x159;
    /// Per-joint MIT command, joint 1 (joints 2..6 follow).
    pub const MIT_1: u16 = 0x15A;
    /// Motor enable / disable.
    pub const MOTOR_ENABLE: u16 = 0x471;
    /// Firmware read: the host's query ([`super::FIRMWARE_QUERY`]) and the arm's reply,
    /// the version text in pieces.
    pub const FIRMWARE_READ: u16 = 0x4AF;
}

/// The data of the firmware query (0x4AF): it asks the arm for its version text and
/// changes nothing on the arm.
pub const FIRMWARE_QUERY: [u8; 8] = [0x01, 0, 0, 0, 0, 0, 0, 0];

/// Arm status codes of 0x2A1 byte 1.
pub mod arm_status {
    /// Normal.
    pub const NORMAL: u8 = 0x00;
    /// Emergency stop.
    pub const EMERGENCY_STOP: u8 = 0x01;
    /// No solution.
    pub const NO_SOLUTION: u8 = 0x02;
    /// Singularity.
    pub const SINGULARITY: u8 = 0x03;
    /// Target angle over limit.
    pub const ANGLE_LIMIT: u8 = 0x04;
    /// Joint communication error.
    pub const JOINT_COMM_ERROR: u8 = 0x05;
    /// Joint brake not released.
    pub const BRAKE_NOT_RELEASED: u8 = 0x06;
    /// Collision detected.
    pub const COLLISION: u8 = 0x07;
}

/// Status bits of the low-speed motor feedback (byte 5) and the gripper feedback (byte 6).
pub mod driver_status {
    /// Supply voltage too low.
    pub const LOW_VOLTAGE: u8 = 1 << 0;
    /// Motor over temperature.
    pub const MOTOR_OVER_TEMPERATURE: u8 = 1 << 1;
    /// Driver over current.
    pub const OVER_CURRENT: u8 = 1 << 2;
    /// Driver over temperature.
    pub const DRIVER_OVER_TEMPERATURE: u8 = 1 << 3;
    /// Collision protection (motors) / sensor error (gripper).
    pub const COLLISION_OR_SENSOR: u8 = 1 << 4;
    /// Driver error.
    pub const DRIVER_ERROR: u8 = 1 << 5;
    /// Driver enabled.
    pub const ENABLED: u8 = 1 << 6;
    /// Stall protection (motors) / homed (gripper).
    pub const STALL_OR_HOMED: u8 = 1 << 7;
}

/// Control mode byte of 0x151 (`ctrl_mode`).
pub const CTRL_MODE_CAN: u8 = 0x01;
/// Move mode byte of 0x151: joint moves.
pub const MOVE_MODE_JOINT: u8 = 0x01;
/// Move mode byte of 0x151: MIT.
pub const MOVE_MODE_MIT: u8 = 0x04;
/// `mit_mode` byte of 0x151: MIT control.
pub const MIT_MODE_MIT: u8 = 0xAD;
/// `mit_mode` byte of 0x151: position-velocity control.
pub const MIT_MODE_POSITION_VELOCITY: u8 = 0x00;
/// Motor selector of 0x471: all motors.
pub const ALL_MOTORS: u8 = 0xFF;
/// Motor selector of 0x471: the gripper.
pub const GRIPPER_MOTOR: u8 = 7;

/// One decoded frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message {
    /// 0x2A1.
    ArmStatus {
        /// Control mode (0 standby, 1 CAN, 2 teach, ...).
        ctrl_mode: u8,
        /// See [`arm_status`].
        arm_status: u8,
        /// Move mode fed back.
        mode_feed: u8,
        /// Teach status.
        teach_status: u8,
        /// 0 arrived, 1 moving.
        motion_status: u8,
        /// Trajectory point number.
        trajectory_num: u8,
        /// Bits 0..=5: joint 1..6 over its angle limit; bits 8..=13: joint 1..6 communication error.
        err_code: u16,
    },
    /// 0x2A5..=0x2A7: joints `2*pair+1` and `2*pair+2`, 0.001 deg.
    JointFeedback {
        /// 0 (J1, J2), 1 (J3, J4), 2 (J5, J6).
        pair: u8,
        /// Angles, 0.001 deg.
        mdeg: [i32; 2],
    },
    /// 0x2A8.
    GripperFeedback {
        /// Stroke, 0.001 mm.
        stroke_um: i32,
        /// Torque, 0.001 N*m.
        torque_mnm: i16,
        /// See [`driver_status`].
        status: u8,
    },
    /// 0x251..=0x256.
    MotorHighSpeed {
        /// Motor 1..=6.
        motor: u8,
        /// Speed, 0.001 rad/s.
        speed_mrad_s: i16,
        /// Current, 0.001 A.
        current_ma: i16,
        /// Motor position (encoder counts).
        position: i32,
    },
    /// 0x261..=0x266.
    MotorLowSpeed {
        /// Motor 1..=6.
        motor: u8,
        /// Supply voltage, 0.1 V.
        voltage_dv: u16,
        /// Driver temperature, deg C.
        driver_temp_c: i16,
        /// Motor temperature, deg C.
        motor_temp_c: i8,
        /// See [`driver_status`].
        status: u8,
        /// Bus current, 0.001 A.
        bus_current_ma: u16,
    },
    /// 0x150.
    MotionControl {
        /// 0x00 none, 0x01 quick stop (damped descent), 0x02 resume (powers down; re-enable).
        emergency_stop: u8,
        /// Trajectory control.
        track_ctrl: u8,
        /// Drag-teach control.
        teach_ctrl: u8,
    },
    /// 0x151.
    ModeControl {
        /// [`CTRL_MODE_CAN`] for CAN control.
        ctrl_mode: u8,
        /// [`MOVE_MODE_JOINT`] or [`MOVE_MODE_MIT`].
        move_mode: u8,
        /// Speed, 0..=100 %.
        speed_percent: u8,
        /// [`MIT_MODE_MIT`] or [`MIT_MODE_POSITION_VELOCITY`].
        mit_mode: u8,
        /// Residence time at offline trajectory points, s.
        residence_time: u8,
        /// Installation position.
        installation: u8,
    },
    /// 0x155..=0x157: joints `2*pair+1` and `2*pair+2`, 0.001 deg.
    JointTarget {
        /// 0 (J1, J2), 1 (J3, J4), 2 (J5, J6).
        pair: u8,
        /// Angles, 0.001 deg.
        mdeg: [i32; 2],
    },
    /// 0x159.
    GripperTarget {
        /// Stroke, 0.001 mm.
        stroke_um: i32,
        /// Effort limit, 0.001 N*m (0..=5000).
        effort_mnm: u16,
        /// 0x00 disable, 0x01 enable, 0x02 disable and clear error, 0x03 enable and clear error.
        control: u8,
        /// 0xAE sets the current stroke as zero.
        set_zero: u8,
    },
    /// 0x15A..=0x15F.
    Mit {
        /// Joint 1..=6.
        joint: u8,
        /// The packed command.
        raw: MitRaw,
    },
    /// 0x471.
    MotorEnable {
        /// 1..=6 joints, 7 gripper, 0xFF all.
        motor: u8,
        /// True: enable (0x02); false: disable (0x01).
        enable: bool,
    },
    /// 0x4AF: from the host, the firmware query ([`FIRMWARE_QUERY`]); from the arm, a
    /// piece of its firmware text (the version is the 8 bytes from `S-V`, as `S-V1.6-3`,
    /// across pieces).
    FirmwareRead {
        /// The frame's bytes (the first `len`).
        data: [u8; 8],
        /// Data bytes, 0..=8.
        len: u8,
    },
}

impl Message {
    /// True for a frame that moves, enables, disables, stops or configures an arm (what
    /// a bring-up check must never send).
    pub fn commands_the_arm(&self) -> bool {
        matches!(
            self,
            Message::MotionControl { .. }
                | Message::ModeControl { .. }
                | Message::JointTarget { .. }
                | Message::GripperTarget { .. }
                | Message::Mit { .. }
                | Message::MotorEnable { .. }
        )
    }
}

/// Why a known frame could not be decoded.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Fewer data bytes than the frame needs.
    #[error("frame {id:03X}: {len} data bytes, {needed} needed")]
    Short {
        /// CAN ID.
        id: u16,
        /// Bytes received.
        len: usize,
        /// Bytes needed.
        needed: usize,
    },
    /// A field holds a value the protocol does not define.
    #[error("frame {id:03X}: {field} = {value:#04x} is not defined")]
    BadField {
        /// CAN ID.
        id: u16,
        /// Field name.
        field: &'static str,
        /// Its value.
        value: u8,
    },
    /// The MIT CRC does not match.
    #[error("frame {id:03X}: MIT CRC {got:#x}, expected {expected:#x}")]
    BadCrc {
        /// CAN ID.
        id: u16,
        /// CRC received.
        got: u8,
        /// CRC computed.
        expected: u8,
    },
}

fn need(frame: &CanFrame, n: usize) -> Result<&[u8], DecodeError> {
    let d = frame.data();
    if d.len() < n {
        return Err(DecodeError::Short { id: frame.id(), len: d.len(), needed: n });
    }
    Ok(d)
}

/// Decodes one frame: `Ok(None)` for an ID this protocol does not use.
pub fn decode(frame: &CanFrame) -> Result<Option<Message>, DecodeError> {
    let id = frame.id();
    let m = match id {
        id::ARM_STATUS => {
            let d = need(frame, 8)?;
            Message::ArmStatus {
                ctrl_mode: d[0],
                arm_status: d[1],
                mode_feed: d[2],
                teach_status: d[3],
                motion_status: d[4],
                trajectory_num: d[5],
                err_code: be_u16(&d[6..8]),
            }
        }
        0x2A5..=0x2A7 => {
            let d = need(frame, 8)?;
            Message::JointFeedback {
                pair: (id - id::JOINT_FEEDBACK_12) as u8,
                mdeg: [be_i32(&d[0..4]), be_i32(&d[4..8])],
            }
        }
        id::GRIPPER_FEEDBACK => {
            let d = need(frame, 7)?;
            Message::GripperFeedback { stroke_um: be_i32(&d[0..4]), torque_mnm: be_i16(&d[4..6]), status: d[6] }
        }
        0x251..=0x256 => {
            let d = need(frame, 8)?;
            Message::MotorHighSpeed {
                motor: (id - id::MOTOR_HIGH_SPEED_1 + 1) as u8,
                speed_mrad_s: be_i16(&d[0..2]),
                current_ma: be_i16(&d[2..4]),
                position: be_i32(&d[4..8]),
            }
        }
        0x261..=0x266 => {
            let d = need(frame, 8)?;
            Message::MotorLowSpeed {
                motor: (id - id::MOTOR_LOW_SPEED_1 + 1) as u8,
                voltage_dv: be_u16(&d[0..2]),
                driver_temp_c: be_i16(&d[2..4]),
                motor_temp_c: d[4] as i8,
                status: d[5],
                bus_current_ma: be_u16(&d[6..8]),
            }
        }
        id::MOTION_CONTROL => {
            let d = need(frame, 3)?;
            if d[0] > 0x02 {
                return Err(DecodeError::BadField { id, field: "emergency_stop", value: d[0] });
            }
            Message::MotionControl { emergency_stop: d[0], track_ctrl: d[1], teach_ctrl: d[2] }
        }
        id::MODE_CONTROL => {
            let d = need(frame, 4)?;
            if d[2] > 100 {
                return Err(DecodeError::BadField { id, field: "speed_percent", value: d[2] });
            }
            Message::ModeControl {
                ctrl_mode: d[0],
                move_mode: d[1],
                speed_percent: d[2],
                mit_mode: d[3],
                residence_time: d.get(4).copied().unwrap_or(0),
                installation: d.get(5).copied().unwrap_or(0),
            }
        }
        0x155..=0x157 => {
            let d = need(frame, 8)?;
            Message::JointTarget { pair: (id - id::JOINT_TARGET_12) as u8, mdeg: [be_i32(&d[0..4]), be_i32(&d[4..8])] }
        }
        id::GRIPPER_TARGET => {
            let d = need(frame, 7)?;
            if d[6] > 0x03 {
                return Err(DecodeError::BadField { id, field: "control", value: d[6] });
            }
            Message::GripperTarget {
                stroke_um: be_i32(&d[0..4]),
                effort_mnm: be_u16(&d[4..6]),
                control: d[6],
                set_zero: d.get(7).copied().unwrap_or(0),
            }
        }
        0x15A..=0x15F => {
            let d = need(frame, 8)?;
            let bytes: [u8; 8] = [d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]];
            let raw =
                MitRaw::from_bytes(&bytes).map_err(|expected| DecodeError::BadCrc { id, got: d[7] & 0xF, expected })?;
            Message::Mit { joint: (id - id::MIT_1 + 1) as u8, raw }
        }
        id::MOTOR_ENABLE => {
            let d = need(frame, 2)?;
            if !(1..=7).contains(&d[0]) && d[0] != ALL_MOTORS {
                return Err(DecodeError::BadField { id, field: "motor", value: d[0] });
            }
            let enable = match d[1] {
                0x01 => false,
                0x02 => true,
                v => return Err(DecodeError::BadField { id, field: "enable_flag", value: v }),
            };
            Message::MotorEnable { motor: d[0], enable }
        }
        id::FIRMWARE_READ => {
            let d = frame.data();
            let mut data = [0u8; 8];
            data[..d.len()].copy_from_slice(d);
            Message::FirmwareRead { data, len: d.len() as u8 }
        }
        _ => return Ok(None),
    };
    Ok(Some(m))
}

fn pair_bytes(a: i32, b: i32) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[0..4].copy_from_slice(&a.to_be_bytes());
    d[4..8].copy_from_slice(&b.to_be_bytes());
    d
}

impl Message {
    /// The frame this message travels in. Index fields out of range (pair > 2, motor
    /// outside 1..=6) are clamped into range.
    pub fn encode(&self) -> CanFrame {
        match *self {
            Message::ArmStatus {
                ctrl_mode,
                arm_status,
                mode_feed,
                teach_status,
                motion_status,
                trajectory_num,
                err_code,
            } => {
                let e = err_code.to_be_bytes();
                CanFrame::with_bytes(
                    id::ARM_STATUS,
                    [ctrl_mode, arm_status, mode_feed, teach_status, motion_status, trajectory_num, e[0], e[1]],
                )
            }
            Message::JointFeedback { pair, mdeg } => {
                CanFrame::with_bytes(id::JOINT_FEEDBACK_12 + pair.min(2) as u16, pair_bytes(mdeg[0], mdeg[1]))
            }
            Message::GripperFeedback { stroke_um, torque_mnm, status } => {
                let (s, t) = (stroke_um.to_be_bytes(), torque_mnm.to_be_bytes());
                CanFrame::with_bytes(id::GRIPPER_FEEDBACK, [s[0], s[1], s[2], s[3], t[0], t[1], status, 0])
            }
            Message::MotorHighSpeed { motor, speed_mrad_s, current_ma, position } => {
                let (v, c, p) = (speed_mrad_s.to_be_bytes(), current_ma.to_be_bytes(), position.to_be_bytes());
                CanFrame::with_bytes(
                    id::MOTOR_HIGH_SPEED_1 + motor.clamp(1, 6) as u16 - 1,
                    [v[0], v[1], c[0], c[1], p[0], p[1], p[2], p[3]],
                )
            }
            Message::MotorLowSpeed { motor, voltage_dv, driver_temp_c, motor_temp_c, status, bus_current_ma } => {
                let (v, t, c) = (voltage_dv.to_be_bytes(), driver_temp_c.to_be_bytes(), bus_current_ma.to_be_bytes());
                CanFrame::with_bytes(
                    id::MOTOR_LOW_SPEED_1 + motor.clamp(1, 6) as u16 - 1,
                    [v[0], v[1], t[0], t[1], motor_temp_c as u8, status, c[0], c[1]],
                )
            }
            Message::MotionControl { emergency_stop, track_ctrl, teach_ctrl } => {
                CanFrame::with_bytes(id::MOTION_CONTROL, [emergency_stop, track_ctrl, teach_ctrl, 0, 0, 0, 0, 0])
            }
            Message::ModeControl { ctrl_mode, move_mode, speed_percent, mit_mode, residence_time, installation } => {
                CanFrame::with_bytes(
                    id::MODE_CONTROL,
                    [ctrl_mode, move_mode, speed_percent, mit_mode, residence_time, installation, 0, 0],
                )
            }
            Message::JointTarget { pair, mdeg } => {
                CanFrame::with_bytes(id::JOINT_TARGET_12 + pair.min(2) as u16, pair_bytes(mdeg[0], mdeg[1]))
            }
            Message::GripperTarget { stroke_um, effort_mnm, control, set_zero } => {
                let (s, e) = (stroke_um.to_be_bytes(), effort_mnm.to_be_bytes());
                CanFrame::with_bytes(id::GRIPPER_TARGET, [s[0], s[1], s[2], s[3], e[0], e[1], control, set_zero])
            }
            Message::Mit { joint, raw } => {
                CanFrame::with_bytes(id::MIT_1 + joint.clamp(1, 6) as u16 - 1, raw.to_bytes())
            }
            Message::MotorEnable { motor, enable } => {
                CanFrame::with_bytes(id::MOTOR_ENABLE, [motor, if enable { 0x02 } else { 0x01 }, 0, 0, 0, 0, 0, 0])
            }
            Message::FirmwareRead { data, len } => CanFrame::new(id::FIRMWARE_READ, &data[..usize::from(len.min(8))]),
        }
    }
}
