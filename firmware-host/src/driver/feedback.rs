//! What one arm reports, with the receive time of every frame group.

use crate::protocol::units::{TORQUE_CONSTANT_NM_PER_A, mdeg_to_rad};
use crate::protocol::{Message, arm_status, driver_status};
use control::FaultSet;

/// Latest feedback of one arm; times are receive times on the driver's clock, ns (0 = never).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ArmFeedback {
    /// Joint angles J1..J6, rad.
    pub joints: [f64; 6],
    /// Receive time of each joint pair frame (0x2A5..0x2A7).
    pub joints_at: [u64; 3],
    /// Joint speeds from the high-speed motor feedback, rad/s.
    pub speeds: [f64; 6],
    /// Motor currents, A.
    pub currents: [f64; 6],
    /// Receive time of each high-speed motor frame (0x251..0x256).
    pub high_speed_at: [u64; 6],
    /// Low-speed status bytes per motor ([`driver_status`]).
    pub motor_status: [u8; 6],
    /// Receive time of each low-speed motor frame (0x261..0x266).
    pub low_speed_at: [u64; 6],
    /// Gripper stroke, mm.
    pub gripper_mm: f64,
    /// Gripper torque, N*m.
    pub gripper_torque: f64,
    /// Gripper status byte ([`driver_status`]).
    pub gripper_status: u8,
    /// Receive time of the gripper frame (0x2A8).
    pub gripper_at: u64,
    /// Gripper opening rate from the last two gripper frames, mm/s.
    pub gripper_rate_mm_s: f64,
    /// Arm status code ([`arm_status`]).
    pub arm_status: u8,
    /// Control mode fed back (1 = CAN control).
    pub ctrl_mode: u8,
    /// Error code bits of 0x2A1.
    pub err_code: u16,
    /// Receive time of the arm status frame (0x2A1).
    pub status_at: u64,
    /// A leader arm on this bus (teaching mode): its joint targets J1..J6, rad, as it
    /// sends them for the follower (0x155..0x157), and its gripper opening (0x159), mm.
    pub leader_joints: [f64; 6],
    /// Leader gripper stroke, mm.
    pub leader_gripper_mm: f64,
    /// Receive time of each leader joint pair frame.
    pub leader_at: [u64; 3],
}

impl ArmFeedback {
    /// Files one decoded feedback message received at `now_ns`; commands are ignored.
    pub fn apply(&mut self, m: &Message, now_ns: u64) {
        match *m {
            Message::JointFeedback { pair, mdeg } if pair < 3 => {
                let p = pair as usize;
                self.joints[2 * p] = mdeg_to_rad(mdeg[0]);
                self.joints[2 * p + 1] = mdeg_to_rad(mdeg[1]);
                self.joints_at[p] = now_ns;
            }
            Message::MotorHighSpeed { motor, speed_mrad_s, current_ma, .. } if (1..=6).contains(&motor) => {
                let k = motor as usize - 1;
                self.speeds[k] = speed_mrad_s as f64 * 1e-3;
                self.currents[k] = current_ma as f64 * 1e-3;
                self.high_speed_at[k] = now_ns;
            }
            Message::MotorLowSpeed { motor, status, .. } if (1..=6).contains(&motor) => {
                let k = motor as usize - 1;
                self.motor_status[k] = status;
                self.low_speed_at[k] = now_ns;
            }
            Message::GripperFeedback { stroke_um, torque_mnm, status } => {
                let mm = stroke_um as f64 * 1e-3;
                if self.gripper_at != 0 && now_ns > self.gripper_at {
                    self.gripper_rate_mm_s = (mm - self.gripper_mm) / ((now_ns - self.gripper_at) as f64 * 1e-9);
                }
                self.gripper_mm = mm;
                self.gripper_torque = torque_mnm as f64 * 1e-3;
                self.gripper_status = status;
                self.gripper_at = now_ns;
            }
            // Control frames on our bus come from a leader arm (SocketCAN does not hand
            // a socket its own frames back).
            Message::JointTarget { pair, mdeg } if pair < 3 => {
                let p = pair as usize;
                self.leader_joints[2 * p] = mdeg_to_rad(mdeg[0]);
                self.leader_joints[2 * p + 1] = mdeg_to_rad(mdeg[1]);
                self.leader_at[p] = now_ns;
            }
            Message::GripperTarget { stroke_um, .. } => self.leader_gripper_mm = stroke_um as f64 * 1e-3,
            Message::ArmStatus { ctrl_mode, arm_status, err_code, .. } => {
                self.ctrl_mode = ctrl_mode;
                self.arm_status = arm_status;
                self.err_code = err_code;
                self.status_at = now_ns;
            }
            _ => {}
        }
    }

    /// Joint efforts from motor currents, N*m.
    pub fn efforts(&self) -> [f64; 6] {
        std::array::from_fn(|k| self.currents[k] * TORQUE_CONSTANT_NM_PER_A[k])
    }

    /// The leader's pose (J1..J6 rad, gripper mm) when all its frames are newer than
    /// `now_ns - max_age_ns`.
    pub fn leader(&self, now_ns: u64, max_age_ns: u64) -> Option<([f64; 6], f64)> {
        let fresh = self.leader_at.iter().all(|t| *t != 0 && now_ns.saturating_sub(*t) <= max_age_ns);
        fresh.then_some((self.leader_joints, self.leader_gripper_mm))
    }

    /// True once every joint pair has been heard from.
    pub fn has_joints(&self) -> bool {
        self.joints_at.iter().all(|t| *t != 0)
    }

    /// True when all six motors and the gripper report their driver enabled.
    pub fn all_enabled(&self) -> bool {
        self.motor_status.iter().all(|s| s & driver_status::ENABLED != 0)
            && self.gripper_status & driver_status::ENABLED != 0
    }

    /// Motors (1..=6) not reporting enabled, and 7 for the gripper.
    pub fn not_enabled(&self) -> Vec<u8> {
        let mut v: Vec<u8> =
            (0..6).filter(|k| self.motor_status[*k] & driver_status::ENABLED == 0).map(|k| k as u8 + 1).collect();
        if self.gripper_status & driver_status::ENABLED == 0 {
            v.push(7);
        }
        v
    }

    /// Faults the arm's own reports say (not staleness: see the driver).
    pub fn reported_faults(&self) -> FaultSet {
        let mut f = FaultSet::NONE;
        match self.arm_status {
            arm_status::EMERGENCY_STOP => f = f.union(FaultSet::ARM_ESTOP),
            arm_status::COLLISION => f = f.union(FaultSet::COLLISION),
            arm_status::JOINT_COMM_ERROR => f = f.union(FaultSet::COMMUNICATION),
            arm_status::ANGLE_LIMIT => f = f.union(FaultSet::JOINT_LIMIT),
            _ => {}
        }
        if self.err_code & 0x003F != 0 {
            f = f.union(FaultSet::JOINT_LIMIT);
        }
        if self.err_code & 0x3F00 != 0 {
            f = f.union(FaultSet::COMMUNICATION);
        }
        for s in self.motor_status.iter().chain([&self.gripper_status]) {
            if s & driver_status::LOW_VOLTAGE != 0 {
                f = f.union(FaultSet::LOW_VOLTAGE);
            }
            if s & (driver_status::MOTOR_OVER_TEMPERATURE | driver_status::DRIVER_OVER_TEMPERATURE) != 0 {
                f = f.union(FaultSet::OVER_TEMPERATURE);
            }
            if s & (driver_status::OVER_CURRENT | driver_status::DRIVER_ERROR) != 0 {
                f = f.union(FaultSet::MOTOR);
            }
        }
        for s in &self.motor_status {
            if s & driver_status::COLLISION_OR_SENSOR != 0 {
                f = f.union(FaultSet::COLLISION);
            }
            if s & driver_status::STALL_OR_HOMED != 0 {
                f = f.union(FaultSet::MOTOR); // stall protection
            }
        }
        if self.gripper_status & driver_status::COLLISION_OR_SENSOR != 0 {
            f = f.union(FaultSet::MOTOR); // gripper sensor error
        }
        f
    }
}
