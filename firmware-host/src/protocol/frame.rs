//! A classic CAN 2.0A data frame, as the Piper arms use: 11-bit ID, up to 8 data bytes.

use core::fmt;

/// One CAN data frame (standard 11-bit ID).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// The largest standard ID.
    pub const MAX_ID: u16 = 0x7FF;

    /// A frame with `id` (masked to 11 bits) and up to 8 bytes of `data` (longer is cut).
    pub fn new(id: u16, data: &[u8]) -> CanFrame {
        let len = data.len().min(8);
        let mut bytes = [0u8; 8];
        bytes[..len].copy_from_slice(&data[..len]);
        CanFrame { id: id & Self::MAX_ID, len: len as u8, data: bytes }
    }

    /// An 8-byte frame.
    pub const fn with_bytes(id: u16, data: [u8; 8]) -> CanFrame {
        CanFrame { id: id & Self::MAX_ID, len: 8, data }
    }

    /// The 11-bit ID.
    pub const fn id(&self) -> u16 {
        self.id
    }

    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// Bits on the wire at worst-case bit stuffing (1 start, 11 ID, RTR, IDE, r0, 4 DLC,
    /// data, 15 CRC, CRC delimiter, ACK slot and delimiter, 7 EOF, 3 interframe; stuffing
    /// adds a bit after every 4 of the 34 + 8n stuffable bits).
    pub fn wire_bits_worst(&self) -> u32 {
        let n = self.len as u32;
        let stuffable = 34 + 8 * n;
        stuffable + (stuffable - 1) / 4 + 13
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// candump's compact form, `2A5#00010203...`.
impl fmt::Display for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

impl embedded_can::Frame for CanFrame {
    fn new(id: impl Into<embedded_can::Id>, data: &[u8]) -> Option<Self> {
        match id.into() {
            embedded_can::Id::Standard(s) if data.len() <= 8 => Some(CanFrame::new(s.as_raw(), data)),
            _ => None,
        }
    }

    fn new_remote(_id: impl Into<embedded_can::Id>, _dlc: usize) -> Option<Self> {
        None // the Piper protocol uses no remote frames
    }

    fn is_extended(&self) -> bool {
        false
    }

    fn is_remote_frame(&self) -> bool {
        false
    }

    fn id(&self) -> embedded_can::Id {
        embedded_can::Id::Standard(embedded_can::StandardId::new(self.id).unwrap_or(embedded_can::StandardId::ZERO))
    }

    fn dlc(&self) -> usize {
        self.len as usize
    }

    fn data(&self) -> &[u8] {
        CanFrame::data(self)
    }
}
