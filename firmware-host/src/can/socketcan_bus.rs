//! The robot's buses: Linux SocketCAN (`can0`, `can1`) through the `socketcan` crate.
//!
//! The socket is non-blocking, receives error frames (bus-off, error-passive, warning),
//! and reports a missing interface with the OS's words. Recovery from bus-off needs the
//! interface's `restart-ms` (set it with `ip link set can0 type can bitrate 1000000
//! restart-ms 100`); [`CanBus::reopen`] reopens the socket once the controller restarted.
//! No CAN hardware or `vcan` module exists on the development machines, so this backend
//! is exercised only up to opening (tests check the error for a missing interface); the
//! frames it carries are the ones the emulated bus carries.

use std::io::ErrorKind;
use std::time::Duration;

use socketcan::{CanFrame as SocketFrame, CanSocket, EmbeddedFrame, Socket, SocketOptions};

use super::{BusError, CanBus, ErrorReport, Incoming};
use crate::protocol::CanFrame;

/// A SocketCAN interface.
pub struct SocketCanBus {
    name: String,
    socket: CanSocket,
}

fn open(name: &str) -> Result<CanSocket, BusError> {
    let err = |cause| BusError::Open { name: name.to_string(), cause };
    let socket = CanSocket::open(name).map_err(err)?;
    socket.set_nonblocking(true).map_err(err)?;
    socket.set_error_filter_accept_all().map_err(err)?;
    Ok(socket)
}

impl SocketCanBus {
    /// Opens interface `name` (e.g. `can0`).
    pub fn open(name: &str) -> Result<SocketCanBus, BusError> {
        Ok(SocketCanBus { name: name.to_string(), socket: open(name)? })
    }

    fn convert(&self, frame: SocketFrame) -> Option<Incoming> {
        match frame {
            SocketFrame::Data(d) => {
                let id = match d.id() {
                    socketcan::Id::Standard(s) => s.as_raw(),
                    socketcan::Id::Extended(_) => return None,
                };
                Some(Incoming::Data(CanFrame::new(id, d.data())))
            }
            SocketFrame::Remote(_) => None,
            SocketFrame::Error(e) => {
                let data = e.data();
                Some(Incoming::Error(ErrorReport {
                    class: e.error_bits(),
                    controller: data.get(1).copied().unwrap_or(0),
                }))
            }
        }
    }
}

impl CanBus for SocketCanBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let id = socketcan::StandardId::new(frame.id()).ok_or_else(|| BusError::Io {
            name: self.name.clone(),
            cause: std::io::Error::new(ErrorKind::InvalidInput, "CAN ID above 0x7FF"),
        })?;
        let out = SocketFrame::new(id, frame.data()).ok_or_else(|| BusError::Io {
            name: self.name.clone(),
            cause: std::io::Error::new(ErrorKind::InvalidInput, "more than 8 data bytes"),
        })?;
        match self.socket.write_frame(&out) {
            Ok(()) => Ok(()),
            // ENOBUFS: the interface's transmit queue is full.
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.raw_os_error() == Some(libc::ENOBUFS) => {
                Err(BusError::TxFull(self.name.clone()))
            }
            Err(cause) => Err(BusError::Io { name: self.name.clone(), cause }),
        }
    }

    fn try_recv(&mut self) -> Result<Option<Incoming>, BusError> {
        loop {
            match self.socket.read_frame() {
                Ok(f) => match self.convert(f) {
                    Some(item) => return Ok(Some(item)),
                    None => continue,
                },
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(None),
                Err(cause) => return Err(BusError::Io { name: self.name.clone(), cause }),
            }
        }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(item) = self.try_recv()? {
                return Ok(Some(item));
            }
            if std::time::Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    fn reopen(&mut self) -> Result<(), BusError> {
        self.socket = open(&self.name)?;
        Ok(())
    }
}
