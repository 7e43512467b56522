//! Unit conversions of the Piper protocol (all fixed point, big-endian on the wire).

/// Joint angles travel in 0.001 degree.
pub fn rad_to_mdeg(rad: f64) -> i32 {
    let v = (rad.to_degrees() * 1000.0).round();
    v.clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// 0.001 degree to rad.
pub fn mdeg_to_rad(mdeg: i32) -> f64 {
    (mdeg as f64 / 1000.0).to_radians()
}

/// Gripper stroke travels in 0.001 mm (um).
pub fn mm_to_um(mm: f64) -> i32 {
    (mm * 1000.0).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// Gripper effort command in 0.001 N*m, 0..=5000.
pub fn nm_to_gripper_effort(nm: f64) -> u16 {
    (nm * 1000.0).round().clamp(0.0, 5000.0) as u16
}

/// Torque constants (N*m per A at the joint) that turn motor current into joint effort,
/// J1-J3 and J4-J6, as the vendor SDK uses them.
pub const TORQUE_CONSTANT_NM_PER_A: [f64; 6] = [1.18125, 1.18125, 1.18125, 0.95844, 0.95844, 0.95844];

pub(crate) fn be_i32(b: &[u8]) -> i32 {
    i32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

pub(crate) fn be_i16(b: &[u8]) -> i16 {
    i16::from_be_bytes([b[0], b[1]])
}

pub(crate) fn be_u16(b: &[u8]) -> u16 {
    u16::from_be_bytes([b[0], b[1]])
}
