//! Fault injection: what can go wrong on a real station, scheduled in the emulator's
//! config or sent at run time as one-line commands (`bus_off left`, `drop 0.05`).

use serde::{Deserialize, Serialize};

/// Which arm (and bus) a fault hits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// The left arm, its bus.
    Left,
    /// The right arm, its bus.
    Right,
}

impl Side {
    /// 0 for left, 1 for right.
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }
}

/// One fault.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Fault {
    /// The bus goes off for `off_ms` (the host gets a bus-off error frame; nothing flows).
    BusOff {
        /// Arm.
        arm: Side,
        /// How long, ms.
        #[serde(default = "default_bus_off_ms")]
        off_ms: f64,
    },
    /// The host's controller goes error-passive (until `recover`).
    ErrorPassive {
        /// Arm.
        arm: Side,
    },
    /// The arm's quick stop engages (until the host sends a resume, 0x150 = 2).
    Estop {
        /// Arm.
        arm: Side,
    },
    /// The arm reports a collision (until a resume).
    Collision {
        /// Arm.
        arm: Side,
    },
    /// A motor driver reports status bits (e.g. 0x04 over-current, 0x02 over-temperature).
    MotorError {
        /// Arm.
        arm: Side,
        /// Motor 1..=6.
        motor: u8,
        /// Status bits of the low-speed feedback.
        bits: u8,
    },
    /// A motor stops answering: its frames cease, the arm reports a communication error.
    SilentMotor {
        /// Arm.
        arm: Side,
        /// Motor 1..=6.
        motor: u8,
    },
    /// A motor's drive powers down (it reports itself disabled and stops following).
    DriveOff {
        /// Arm.
        arm: Side,
        /// Motor 1..=6.
        motor: u8,
    },
    /// The whole arm stops sending.
    SilentArm {
        /// Arm.
        arm: Side,
    },
    /// A joint's reading is off by `rad` (J1..J6, rad; 7: the gripper, in opening): a
    /// slipped encoder, or a joint moved beyond its limit by hand while unpowered.
    JointOffset {
        /// Arm.
        arm: Side,
        /// Joint 1..=6, or 7 for the gripper.
        joint: u8,
        /// Offset, rad (gripper: opening).
        rad: f64,
    },
    /// Each feedback frame is lost with this probability (both buses).
    Drop {
        /// Probability 0..=1.
        probability: f64,
    },
    /// Feedback frames arrive this late (both buses).
    Delay {
        /// Delay, ms.
        ms: f64,
    },
    /// Random frames (unknown IDs, truncated known frames, bad MIT CRCs) at this rate.
    Garbage {
        /// Frames per second per bus.
        per_s: f64,
    },
    /// Clears injected bus, motor, reading and silence faults on an arm (not e-stop or collision:
    /// those need the host's resume).
    Recover {
        /// Arm.
        arm: Side,
    },
    /// A camera of the rig (by its index in the rig file) stops sending frames.
    CameraSilent {
        /// Index in the rig, from 0.
        camera: u8,
    },
    /// The camera sends frames again.
    CameraRecover {
        /// Index in the rig, from 0.
        camera: u8,
    },
}

fn default_bus_off_ms() -> f64 {
    200.0
}

/// A fault at a time of the emulator's clock. (Unknown keys are refused by [`Fault`]:
/// serde cannot deny them on a struct with a flattened field.)
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduledFault {
    /// When, s after the emulator started.
    pub at_s: f64,
    /// What.
    #[serde(flatten)]
    pub fault: Fault,
}

fn side(word: Option<&str>) -> Result<Side, String> {
    match word {
        Some("left") => Ok(Side::Left),
        Some("right") => Ok(Side::Right),
        Some(w) => Err(format!("{w:?} is not an arm (left or right)")),
        None => Err("missing the arm (left or right)".into()),
    }
}

fn number<T: std::str::FromStr>(word: Option<&str>, what: &str) -> Result<T, String> {
    let w = word.ok_or_else(|| format!("missing {what}"))?;
    let w = w.trim();
    if let Some(hex) = w.strip_prefix("0x") {
        // Only integer fields are written in hex.
        return u64::from_str_radix(hex, 16)
            .ok()
            .and_then(|v| v.to_string().parse().ok())
            .ok_or_else(|| format!("{w:?} is not a valid {what}"));
    }
    w.parse().map_err(|_| format!("{w:?} is not a valid {what}"))
}

fn camera(word: Option<&str>) -> Result<u8, String> {
    let c: u8 = number(word, "camera index")?;
    if usize::from(c) >= MAX_CAMERAS {
        return Err(format!("camera {c} is not 0..{MAX_CAMERAS}"));
    }
    Ok(c)
}

/// Cameras a camera fault can name (bits of a mask).
pub const MAX_CAMERAS: usize = 32;

fn motor(word: Option<&str>) -> Result<u8, String> {
    let m: u8 = number(word, "motor number")?;
    if !(1..=6).contains(&m) {
        return Err(format!("motor {m} is not 1..=6"));
    }
    Ok(m)
}

/// Parses a run-time command: `bus_off left [ms]`, `error_passive right`, `estop left`,
/// `collision left`, `motor_error left 3 0x04`, `silent_motor left 3`, `drive_off left 2`, `silent_arm right`,
/// `joint_offset left 3 2.5`,
/// `drop 0.05`, `delay 30`, `garbage 100`, `recover left`, `camera_silent 0`, `camera_recover 0`.
pub fn parse_command(line: &str) -> Result<Fault, String> {
    let mut w = line.split_whitespace();
    let kind = w.next().ok_or("empty command")?;
    let fault = match kind {
        "bus_off" => {
            let arm = side(w.next())?;
            let off_ms = match w.next() {
                Some(ms) => number(Some(ms), "duration in ms")?,
                None => default_bus_off_ms(),
            };
            Fault::BusOff { arm, off_ms }
        }
        "error_passive" => Fault::ErrorPassive { arm: side(w.next())? },
        "estop" => Fault::Estop { arm: side(w.next())? },
        "collision" => Fault::Collision { arm: side(w.next())? },
        "motor_error" => {
            Fault::MotorError { arm: side(w.next())?, motor: motor(w.next())?, bits: number(w.next(), "status bits")? }
        }
        "silent_motor" => Fault::SilentMotor { arm: side(w.next())?, motor: motor(w.next())? },
        "silent_arm" => Fault::SilentArm { arm: side(w.next())? },
        "drive_off" => Fault::DriveOff { arm: side(w.next())?, motor: motor(w.next())? },
        "joint_offset" => {
            let arm = side(w.next())?;
            let joint: u8 = number(w.next(), "joint number")?;
            if !(1..=7).contains(&joint) {
                return Err(format!("joint {joint} is not 1..=7 (7: the gripper)"));
            }
            let rad: f64 = number(w.next(), "offset in rad")?;
            if !rad.is_finite() {
                return Err(format!("offset {rad} is not a finite number of rad"));
            }
            Fault::JointOffset { arm, joint, rad }
        }
        "drop" => {
            let probability: f64 = number(w.next(), "probability")?;
            if !(0.0..=1.0).contains(&probability) {
                return Err(format!("probability {probability} is not within 0..=1"));
            }
            Fault::Drop { probability }
        }
        "delay" => Fault::Delay { ms: number(w.next(), "delay in ms")? },
        "garbage" => Fault::Garbage { per_s: number(w.next(), "frames per second")? },
        "recover" => Fault::Recover { arm: side(w.next())? },
        "camera_silent" => Fault::CameraSilent { camera: camera(w.next())? },
        "camera_recover" => Fault::CameraRecover { camera: camera(w.next())? },
        other => return Err(format!("unknown fault {other:?}")),
    };
    if let Some(extra) = w.next() {
        return Err(format!("unexpected {extra:?} after the command"));
    }
    Ok(fault)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_time_commands_parse_and_bad_ones_say_why() {
        assert_eq!(parse_command("bus_off left"), Ok(Fault::BusOff { arm: Side::Left, off_ms: 200.0 }));
        assert_eq!(parse_command("bus_off right 50"), Ok(Fault::BusOff { arm: Side::Right, off_ms: 50.0 }));
        assert_eq!(
            parse_command("motor_error left 3 0x04"),
            Ok(Fault::MotorError { arm: Side::Left, motor: 3, bits: 4 })
        );
        assert_eq!(parse_command("drop 0.05"), Ok(Fault::Drop { probability: 0.05 }));
        assert_eq!(
            parse_command("joint_offset right 3 -2.5"),
            Ok(Fault::JointOffset { arm: Side::Right, joint: 3, rad: -2.5 })
        );
        assert!(parse_command("joint_offset right 8 1").unwrap_err().contains("1..=7"));
        assert!(parse_command("joint_offset right 2 inf").unwrap_err().contains("finite"));
        assert_eq!(parse_command("camera_silent 2"), Ok(Fault::CameraSilent { camera: 2 }));
        assert!(parse_command("camera_silent 32").unwrap_err().contains("not 0..32"));
        assert!(parse_command("drop 2").unwrap_err().contains("0..=1"));
        assert!(parse_command("estop middle").unwrap_err().contains("not an arm"));
        assert!(parse_command("silent_motor left 9").unwrap_err().contains("1..=6"));
        assert!(parse_command("explode").unwrap_err().contains("unknown fault"));
        assert!(parse_command("estop left now").unwrap_err().contains("unexpected"));
    }

    #[test]
    fn scheduled_faults_read_from_toml_and_refuse_unknown_keys() {
        #[derive(serde::Deserialize)]
        struct F {
            faults: Vec<ScheduledFault>,
        }
        let ok: F =
            toml::from_str("faults = [{ at_s = 1.5, kind = \"silent_motor\", arm = \"right\", motor = 4 }]").unwrap();
        assert_eq!(
            ok.faults[0],
            ScheduledFault { at_s: 1.5, fault: Fault::SilentMotor { arm: Side::Right, motor: 4 } }
        );
        let bad = toml::from_str::<F>("faults = [{ at_s = 1.0, kind = \"estop\", arm = \"left\", oops = 1 }]");
        assert!(bad.err().unwrap().to_string().contains("oops"));
    }
}
