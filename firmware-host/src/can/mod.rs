//! The CAN bus seam: the driver and the emulator talk to a [`CanBus`], whether it is the
//! Linux `socketcan` interface of the robot ([`socketcan_bus`]) or the emulated bus over
//! Unix datagram sockets ([`emulated`]). Recorded traffic replays from candump logs
//! ([`candump`]).
//!
//! Both backends report the controller's state the way Linux does, with error frames
//! (`linux/can/error.h`): bus-off, error-passive and error-warning arrive as
//! [`Incoming::Error`], so the driver has one code path for real and emulated faults.

pub mod candump;
pub mod emulated;
pub mod socketcan_bus;

use crate::protocol::CanFrame;

/// Something read from the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Incoming {
    /// A data frame.
    Data(CanFrame),
    /// A controller error report.
    Error(ErrorReport),
}

/// A controller error report (an error frame's class bits, as `linux/can/error.h`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ErrorReport {
    /// `CAN_ERR_*` class bits of the error frame's ID.
    pub class: u32,
    /// Controller status byte (`data[1]`, `CAN_ERR_CRTL_*`).
    pub controller: u8,
}

/// Error-frame constants from `linux/can/error.h`.
pub mod errors {
    /// The error-frame flag of a `can_id`.
    pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
    /// Controller problems (details in `data[1]`).
    pub const CAN_ERR_CRTL: u32 = 0x0000_0004;
    /// Bus off.
    pub const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
    /// Controller restarted.
    pub const CAN_ERR_RESTARTED: u32 = 0x0000_0100;
    /// No ACK on transmission.
    pub const CAN_ERR_ACK: u32 = 0x0000_0020;
    /// Reached warning level for RX errors.
    pub const CAN_ERR_CRTL_RX_WARNING: u8 = 0x04;
    /// Reached warning level for TX errors.
    pub const CAN_ERR_CRTL_TX_WARNING: u8 = 0x08;
    /// Reached error-passive status RX.
    pub const CAN_ERR_CRTL_RX_PASSIVE: u8 = 0x10;
    /// Reached error-passive status TX.
    pub const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;
    /// Recovered to error-active state.
    pub const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;
}

/// The controller state an error report implies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BusHealth {
    /// Error-active: normal.
    Active,
    /// Error counters above the warning level.
    Warning,
    /// Error-passive: the node no longer signals errors; frames may be lost.
    Passive,
    /// Bus-off: the node is disconnected from the bus.
    Off,
}

impl ErrorReport {
    /// The state this report puts the controller in (`None`: the report changes nothing).
    pub fn health(&self) -> Option<BusHealth> {
        use errors::*;
        if self.class & CAN_ERR_BUSOFF != 0 {
            return Some(BusHealth::Off);
        }
        if self.class & CAN_ERR_RESTARTED != 0 {
            return Some(BusHealth::Active);
        }
        if self.class & CAN_ERR_CRTL != 0 {
            let c = self.controller;
            if c & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE) != 0 {
                return Some(BusHealth::Passive);
            }
            if c & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING) != 0 {
                return Some(BusHealth::Warning);
            }
            if c & CAN_ERR_CRTL_ACTIVE != 0 {
                return Some(BusHealth::Active);
            }
        }
        None
    }

    /// A bus-off report.
    pub const BUS_OFF: ErrorReport = ErrorReport { class: errors::CAN_ERR_BUSOFF, controller: 0 };
    /// An error-passive report.
    pub const PASSIVE: ErrorReport =
        ErrorReport { class: errors::CAN_ERR_CRTL, controller: errors::CAN_ERR_CRTL_TX_PASSIVE };
    /// A controller-restarted report (back to error-active).
    pub const RESTARTED: ErrorReport = ErrorReport { class: errors::CAN_ERR_RESTARTED, controller: 0 };
}

/// Why a bus operation failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The interface does not exist or cannot be opened.
    #[error("CAN interface {name}: {cause}")]
    Open {
        /// Interface name.
        name: String,
        /// What the OS said.
        cause: std::io::Error,
    },
    /// The transmit queue is full; the frame was not sent.
    #[error("CAN interface {0}: transmit queue full")]
    TxFull(String),
    /// Nobody acknowledged the frame (no node on the bus).
    #[error("CAN interface {0}: no node answers (no ACK)")]
    NoAck(String),
    /// Any other OS error.
    #[error("CAN interface {name}: {cause}")]
    Io {
        /// Interface name.
        name: String,
        /// What the OS said.
        cause: std::io::Error,
    },
}

/// A CAN bus endpoint. Sends and receives never block (the control tick calls them);
/// [`CanBus::recv_timeout`] is for threads that may wait.
pub trait CanBus: Send {
    /// The interface's name (`can0`).
    fn name(&self) -> &str;

    /// Queues one frame for transmission without blocking.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;

    /// Transmits what [`CanBus::send`] queued, if the backend batches (the emulated bus
    /// does; SocketCAN sends at once and this does nothing).
    fn flush(&mut self) -> Result<(), BusError> {
        Ok(())
    }

    /// The next received item, if one is waiting.
    fn try_recv(&mut self) -> Result<Option<Incoming>, BusError>;

    /// The next received item, waiting up to `timeout`.
    fn recv_timeout(&mut self, timeout: std::time::Duration) -> Result<Option<Incoming>, BusError>;

    /// Closes and opens the interface again (after bus-off).
    fn reopen(&mut self) -> Result<(), BusError>;
}

/// Monotonic clock, ns (CLOCK_MONOTONIC, the clock of the control loop's pacer).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes only the struct it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
