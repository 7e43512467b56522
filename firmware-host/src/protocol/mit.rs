//! Per-joint MIT commands (0x15A..0x15F): position, velocity, gains and feed-forward
//! torque packed into 62 bits, with a 4-bit CRC in the last nibble.

/// Ranges the packed fields map onto.
pub const POSITION_RANGE_RAD: (f64, f64) = (-12.5, 12.5);
/// Velocity range, rad/s.
pub const VELOCITY_RANGE_RAD_S: (f64, f64) = (-45.0, 45.0);
/// Position gain range.
pub const KP_RANGE: (f64, f64) = (0.0, 500.0);
/// Velocity gain range.
pub const KD_RANGE: (f64, f64) = (-5.0, 5.0);
/// Feed-forward torque range, N*m.
pub const TORQUE_RANGE_NM: (f64, f64) = (-8.0, 8.0);

/// One MIT command in physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MitCommand {
    /// Position target, rad.
    pub position: f64,
    /// Velocity target, rad/s.
    pub velocity: f64,
    /// Position gain.
    pub kp: f64,
    /// Velocity gain.
    pub kd: f64,
    /// Feed-forward torque, N*m.
    pub torque: f64,
}

/// The packed fields (unsigned fixed point over the ranges above).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MitRaw {
    /// 16 bits.
    pub position: u16,
    /// 12 bits.
    pub velocity: u16,
    /// 12 bits.
    pub kp: u16,
    /// 12 bits.
    pub kd: u16,
    /// 8 bits.
    pub torque: u8,
}

fn to_uint(x: f64, (lo, hi): (f64, f64), bits: u32) -> u16 {
    let max = ((1u32 << bits) - 1) as f64;
    let x = if x.is_finite() { x.clamp(lo, hi) } else { 0.0f64.clamp(lo, hi) };
    ((x - lo) * max / (hi - lo)).round() as u16
}

fn to_float(v: u16, (lo, hi): (f64, f64), bits: u32) -> f64 {
    let max = ((1u32 << bits) - 1) as f64;
    lo + v as f64 * (hi - lo) / max
}

impl MitCommand {
    /// Packs into the wire fields (values outside the ranges are clamped; NaN becomes 0).
    pub fn to_raw(&self) -> MitRaw {
        MitRaw {
            position: to_uint(self.position, POSITION_RANGE_RAD, 16),
            velocity: to_uint(self.velocity, VELOCITY_RANGE_RAD_S, 12),
            kp: to_uint(self.kp, KP_RANGE, 12),
            kd: to_uint(self.kd, KD_RANGE, 12),
            torque: to_uint(self.torque, TORQUE_RANGE_NM, 8) as u8,
        }
    }
}

impl MitRaw {
    /// Back to physical units.
    pub fn to_command(&self) -> MitCommand {
        MitCommand {
            position: to_float(self.position, POSITION_RANGE_RAD, 16),
            velocity: to_float(self.velocity, VELOCITY_RANGE_RAD_S, 12),
            kp: to_float(self.kp, KP_RANGE, 12),
            kd: to_float(self.kd, KD_RANGE, 12),
            torque: to_float(self.torque as u16, TORQUE_RANGE_NM, 8),
        }
    }

    /// The 8 data bytes, CRC included.
    pub fn to_bytes(&self) -> [u8; 8] {
        let mut b = [0u8; 8];
        b[0..2].copy_from_slice(&self.position.to_be_bytes());
        b[2] = (self.velocity >> 4) as u8;
        b[3] = (((self.velocity & 0xF) << 4) as u8) | ((self.kp >> 8) & 0xF) as u8;
        b[4] = (self.kp & 0xFF) as u8;
        b[5] = (self.kd >> 4) as u8;
        b[6] = (((self.kd & 0xF) << 4) as u8) | (self.torque >> 4);
        b[7] = (self.torque << 4) | crc(&b);
        b
    }

    /// Unpacks 8 bytes; `Err(expected_crc)` when the CRC does not match.
    pub fn from_bytes(b: &[u8; 8]) -> Result<MitRaw, u8> {
        let expected = crc(b);
        if b[7] & 0xF != expected {
            return Err(expected);
        }
        Ok(MitRaw {
            position: u16::from_be_bytes([b[0], b[1]]),
            velocity: ((b[2] as u16) << 4) | (b[3] >> 4) as u16,
            kp: (((b[3] & 0xF) as u16) << 8) | b[4] as u16,
            kd: ((b[5] as u16) << 4) | (b[6] >> 4) as u16,
            torque: ((b[6] & 0xF) << 4) | (b[7] >> 4),
        })
    }
}

/// XOR of bytes 0..=6, low nibble.
pub fn crc(b: &[u8; 8]) -> u8 {
    b[..7].iter().fold(0u8, |a, x| a ^ x) & 0xF
}
