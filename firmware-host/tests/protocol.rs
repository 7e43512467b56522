//! The Piper protocol codec: round trips, the vendor's documented frames, unit
//! conversions, candump replay, and fuzzed input that never panics.

use firmware_host::can::candump;
use firmware_host::protocol::units::{mdeg_to_rad, rad_to_mdeg};
use firmware_host::protocol::{CanFrame, DecodeError, Message, MitCommand, MitRaw, decode};
use proptest::prelude::*;

fn frame(id: u16, hex: &str) -> CanFrame {
    let bytes: Vec<u8> = (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect();
    CanFrame::new(id, &bytes)
}

#[test]
fn the_vendor_documented_enable_and_mit_sequence_decodes() {
    // piper_sdk's MIT example: mode frame 151#010164AD (CAN control, MOVE J, 100 %, MIT),
    // then enable of all motors and the gripper.
    let mode = decode(&frame(0x151, "010164AD00000000")).unwrap().unwrap();
    assert_eq!(
        mode,
        Message::ModeControl {
            ctrl_mode: 0x01,
            move_mode: 0x01,
            speed_percent: 100,
            mit_mode: 0xAD,
            residence_time: 0,
            installation: 0
        }
    );
    assert_eq!(
        decode(&frame(0x471, "0702000000000000")).unwrap(),
        Some(Message::MotorEnable { motor: 7, enable: true })
    );
    assert_eq!(
        decode(&frame(0x471, "FF02000000000000")).unwrap(),
        Some(Message::MotorEnable { motor: 0xFF, enable: true })
    );
    assert_eq!(decode(&frame(0x471, "FF01")).unwrap(), Some(Message::MotorEnable { motor: 0xFF, enable: false }));
    // And they encode back to the same bytes.
    assert_eq!(mode.encode().to_string(), "151#010164AD00000000");
    assert_eq!(Message::MotorEnable { motor: 7, enable: true }.encode().to_string(), "471#0702000000000000");
}

#[test]
fn joint_feedback_is_big_endian_millidegrees() {
    // J1 = +90.000 deg (0x00015F90), J2 = -45.5 deg.
    let m = decode(&frame(0x2A5, "00015F90FFFF4E44")).unwrap().unwrap();
    assert_eq!(m, Message::JointFeedback { pair: 0, mdeg: [90_000, -45_500] });
    assert!((mdeg_to_rad(90_000) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert_eq!(rad_to_mdeg(-45.5f64.to_radians()), -45_500);
    // The gripper: 35.000 mm, 1.200 N*m, enabled and homed.
    let g = decode(&frame(0x2A8, "000088B804B0C000")).unwrap().unwrap();
    assert_eq!(g, Message::GripperFeedback { stroke_um: 35_000, torque_mnm: 1200, status: 0xC0 });
}

#[test]
fn every_message_round_trips() {
    let raw = MitCommand { position: 0.5, velocity: -1.0, kp: 10.0, kd: 0.8, torque: 0.2 }.to_raw();
    let all = [
        Message::ArmStatus {
            ctrl_mode: 1,
            arm_status: 7,
            mode_feed: 1,
            teach_status: 0,
            motion_status: 1,
            trajectory_num: 3,
            err_code: 0x0203,
        },
        Message::JointFeedback { pair: 2, mdeg: [-1, 179_999] },
        Message::GripperFeedback { stroke_um: 70_000, torque_mnm: -5, status: 0x40 },
        Message::MotorHighSpeed { motor: 6, speed_mrad_s: -3000, current_ma: 1500, position: -12345 },
        Message::MotorLowSpeed {
            motor: 1,
            voltage_dv: 241,
            driver_temp_c: -5,
            motor_temp_c: -3,
            status: 0x44,
            bus_current_ma: 900,
        },
        Message::MotionControl { emergency_stop: 2, track_ctrl: 0, teach_ctrl: 0 },
        Message::ModeControl {
            ctrl_mode: 1,
            move_mode: 4,
            speed_percent: 30,
            mit_mode: 0,
            residence_time: 0,
            installation: 1,
        },
        Message::JointTarget { pair: 1, mdeg: [12_345, -67_890] },
        Message::GripperTarget { stroke_um: 10_000, effort_mnm: 1000, control: 1, set_zero: 0 },
        Message::Mit { joint: 3, raw },
        Message::MotorEnable { motor: 4, enable: false },
        Message::FirmwareRead { data: firmware_host::protocol::FIRMWARE_QUERY, len: 8 },
        Message::FirmwareRead { data: *b"S-V1.8\0\0", len: 6 },
    ];
    for m in all {
        assert_eq!(decode(&m.encode()), Ok(Some(m)), "{m:?}");
    }
}

#[test]
fn mit_packs_with_the_crc_and_rejects_a_bad_one() {
    let cmd = MitCommand { position: 1.0, velocity: 2.0, kp: 50.0, kd: 1.0, torque: -1.0 };
    let raw = cmd.to_raw();
    let bytes = raw.to_bytes();
    assert_eq!(bytes[7] & 0xF, bytes[..7].iter().fold(0, |a, b| a ^ b) & 0xF);
    let back = MitRaw::from_bytes(&bytes).unwrap().to_command();
    // Quantisation: 25 rad / 65535, 90 rad/s / 4095, 500 / 4095, 10 / 4095, 16 N*m / 255.
    assert!((back.position - 1.0).abs() < 4e-4 && (back.velocity - 2.0).abs() < 0.03);
    assert!((back.kp - 50.0).abs() < 0.07 && (back.kd - 1.0).abs() < 0.003 && (back.torque + 1.0).abs() < 0.04);
    let mut bad = bytes;
    bad[7] ^= 0x01;
    assert!(matches!(decode(&CanFrame::with_bytes(0x15C, bad)), Err(DecodeError::BadCrc { id: 0x15C, .. })));
}

#[test]
fn malformed_known_frames_are_errors_and_unknown_ids_are_none() {
    assert!(matches!(decode(&frame(0x2A5, "0001")), Err(DecodeError::Short { id: 0x2A5, len: 2, needed: 8 })));
    assert!(matches!(decode(&frame(0x471, "0903")), Err(DecodeError::BadField { field: "motor", .. })));
    assert!(matches!(decode(&frame(0x471, "0103")), Err(DecodeError::BadField { field: "enable_flag", .. })));
    assert!(matches!(decode(&frame(0x151, "0101FF00")), Err(DecodeError::BadField { field: "speed_percent", .. })));
    assert_eq!(decode(&frame(0x123, "00")), Ok(None));
    let e = decode(&frame(0x2A1, "00")).unwrap_err().to_string();
    assert_eq!(e, "frame 2A1: 1 data bytes, 8 needed");
}

#[test]
fn a_candump_log_replays_through_the_decoder() {
    let log = "\
(1700000000.000100) can0 151#010164AD00000000
(1700000000.000200) can0 471#FF02000000000000
(1700000000.004000) can0 2A5#00015F90FFFF4E44
# a comment
(1700000000.004100) can0 2A8#000088B804B0C000
(1700000000.004200) can0 3FF#DEADBEEF
  can1  2A6   [8]  00 00 00 00 00 00 03 E8
";
    let frames = candump::parse(log).unwrap();
    assert_eq!(frames.len(), 6);
    assert_eq!(frames[2].time_s, Some(1700000000.004));
    assert_eq!(frames[5].interface, "can1");
    let decoded: Vec<_> = frames.iter().map(|f| decode(&f.frame)).collect();
    assert_eq!(decoded.iter().filter(|d| matches!(d, Ok(Some(_)))).count(), 5);
    assert_eq!(decoded[4], Ok(None)); // unknown ID, counted by the caller
    assert_eq!(decoded[5], Ok(Some(Message::JointFeedback { pair: 1, mdeg: [0, 1000] })));
    let err = candump::parse("(1.0) can0 2A5#0G\n").unwrap_err();
    assert_eq!(err.line, 1);
}

proptest! {
    #[test]
    fn fuzzed_frames_never_panic(id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
        let f = CanFrame::new(id, &data);
        if let Ok(Some(m)) = decode(&f) {
            // Whatever decodes re-encodes to a frame that decodes the same.
            prop_assert_eq!(decode(&m.encode()), Ok(Some(m)));
        }
    }

    #[test]
    fn fuzzed_candump_text_never_panics(text in "\\PC{0,80}") {
        let _ = candump::parse(&text);
    }

    #[test]
    fn mit_fields_round_trip_exactly(p in any::<u16>(), v in 0u16..4096, kp in 0u16..4096, kd in 0u16..4096, t in any::<u8>()) {
        let raw = MitRaw { position: p, velocity: v, kp, kd, torque: t };
        prop_assert_eq!(MitRaw::from_bytes(&raw.to_bytes()), Ok(raw));
    }
}
