//! The emulated bus: CAN frames between processes on one machine over Unix datagram
//! sockets, so tests and the emulator need no `vcan` kernel module.
//!
//! A bus named `can0` in directory `dir` has two endpoints, `dir/can0.host` (the
//! driver) and `dir/can0.dev` (the arm, or its emulator); each binds its own path and
//! sends to the other's. A frame is 16 bytes, laid out like Linux's `struct can_frame`:
//! `can_id` (u32, little-endian, `CAN_ERR_FLAG` for error frames), `len`, three padding
//! bytes, eight data bytes. Frames queued by [`CanBus::send`] travel together in one
//! datagram at [`CanBus::flush`] (a tick's commands, a step's feedback): Linux queues
//! only `net.unix.max_dgram_qlen` datagrams per socket (10 by default), so one datagram
//! per frame would overflow at once. A flush to a peer that is not there fails with
//! [`BusError::NoAck`], as a lone CAN node sees no acknowledgement; one the peer has no
//! room for fails with [`BusError::TxFull`] (the frames are lost, as on an overrun bus).
//! A stale socket file left by a killed process is removed when an endpoint binds.

use std::io::ErrorKind;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::errors::CAN_ERR_FLAG;
use super::{BusError, CanBus, ErrorReport, Incoming};
use crate::protocol::CanFrame;

/// Which end of an emulated bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The driver (`firmware-host run`).
    Host,
    /// The arm (`firmware-host emulate`).
    Device,
}

/// One endpoint of an emulated bus.
pub struct EmulatedBus {
    name: String,
    own: PathBuf,
    peer: PathBuf,
    socket: UnixDatagram,
    /// Frames waiting for the next flush (capacity reserved up front: no allocation).
    outgoing: Vec<u8>,
    /// Frames of the last datagram not yet handed out.
    incoming: std::collections::VecDeque<Incoming>,
}

/// Frames per datagram at most (a flush sends a full batch early).
pub const MAX_BATCH: usize = 64;
const FRAME_BYTES: usize = 16;

/// The 16 bytes of one frame.
pub fn encode_datagram(item: &Incoming) -> [u8; 16] {
    let mut b = [0u8; 16];
    match item {
        Incoming::Data(f) => {
            b[0..4].copy_from_slice(&(f.id() as u32).to_le_bytes());
            b[4] = f.data().len() as u8;
            b[8..8 + f.data().len()].copy_from_slice(f.data());
        }
        Incoming::Error(e) => {
            b[0..4].copy_from_slice(&(CAN_ERR_FLAG | e.class).to_le_bytes());
            b[4] = 8;
            b[9] = e.controller;
        }
    }
    b
}

/// Parses one frame's 16 bytes; `None` when they are not a well-formed frame.
pub fn decode_datagram(b: &[u8]) -> Option<Incoming> {
    if b.len() != 16 || b[4] > 8 {
        return None;
    }
    let can_id = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    if can_id & CAN_ERR_FLAG != 0 {
        return Some(Incoming::Error(ErrorReport { class: can_id & 0x1FFF_FFFF, controller: b[9] }));
    }
    if can_id > CanFrame::MAX_ID as u32 {
        return None; // extended or remote frames: not on a Piper bus
    }
    Some(Incoming::Data(CanFrame::new(can_id as u16, &b[8..8 + b[4] as usize])))
}

fn paths(dir: &Path, name: &str, side: Side) -> (PathBuf, PathBuf) {
    let (host, dev) = (dir.join(format!("{name}.host")), dir.join(format!("{name}.dev")));
    match side {
        Side::Host => (host, dev),
        Side::Device => (dev, host),
    }
}

fn bind(name: &str, own: &Path) -> Result<UnixDatagram, BusError> {
    let open = |cause| BusError::Open { name: name.to_string(), cause };
    if let Some(dir) = own.parent() {
        std::fs::create_dir_all(dir).map_err(open)?;
    }
    let _ = std::fs::remove_file(own); // stale endpoint of a killed process
    let socket = UnixDatagram::bind(own).map_err(open)?;
    socket.set_nonblocking(true).map_err(open)?;
    Ok(socket)
}

impl EmulatedBus {
    /// Opens `side` of bus `name` in `dir`.
    pub fn open(dir: &Path, name: &str, side: Side) -> Result<EmulatedBus, BusError> {
        let (own, peer) = paths(dir, name, side);
        let socket = bind(name, &own)?;
        Ok(EmulatedBus {
            name: name.to_string(),
            own,
            peer,
            socket,
            outgoing: Vec::with_capacity(MAX_BATCH * FRAME_BYTES),
            incoming: std::collections::VecDeque::with_capacity(MAX_BATCH),
        })
    }

    /// Sends an error report to the peer now (the emulator's bus-off / error-passive injection).
    pub fn send_error(&mut self, report: ErrorReport) -> Result<(), BusError> {
        self.queue(&Incoming::Error(report))?;
        self.flush()
    }

    fn queue(&mut self, item: &Incoming) -> Result<(), BusError> {
        if self.outgoing.len() >= MAX_BATCH * FRAME_BYTES {
            self.flush()?;
        }
        self.outgoing.extend_from_slice(&encode_datagram(item));
        Ok(())
    }

    fn transmit(&mut self) -> Result<(), BusError> {
        if self.outgoing.is_empty() {
            return Ok(());
        }
        let sent = self.socket.send_to(&self.outgoing, &self.peer);
        self.outgoing.clear();
        match sent {
            Ok(_) => Ok(()),
            Err(e) if e.kind() == ErrorKind::WouldBlock => Err(BusError::TxFull(self.name.clone())),
            Err(e) if matches!(e.kind(), ErrorKind::NotFound | ErrorKind::ConnectionRefused) => {
                Err(BusError::NoAck(self.name.clone()))
            }
            Err(cause) => Err(BusError::Io { name: self.name.clone(), cause }),
        }
    }

    fn read(&mut self) -> Result<Option<Incoming>, BusError> {
        let mut buf = [0u8; MAX_BATCH * FRAME_BYTES];
        loop {
            if let Some(item) = self.incoming.pop_front() {
                return Ok(Some(item));
            }
            match self.socket.recv(&mut buf) {
                // Malformed frames are dropped, as a controller drops a bad frame.
                Ok(n) => {
                    for chunk in buf[..n].chunks(FRAME_BYTES) {
                        if let Some(item) = decode_datagram(chunk) {
                            self.incoming.push_back(item);
                        }
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => return Ok(None),
                Err(cause) => return Err(BusError::Io { name: self.name.clone(), cause }),
            }
        }
    }
}

impl CanBus for EmulatedBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.queue(&Incoming::Data(*frame))
    }

    fn flush(&mut self) -> Result<(), BusError> {
        self.transmit()
    }

    fn try_recv(&mut self) -> Result<Option<Incoming>, BusError> {
        self.read()
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Incoming>, BusError> {
        let name = self.name.clone();
        let io = |cause| BusError::Io { name: name.clone(), cause };
        if timeout.is_zero() {
            return self.read();
        }
        self.socket.set_nonblocking(false).map_err(io)?;
        self.socket.set_read_timeout(Some(timeout)).map_err(io)?;
        let got = self.read();
        self.socket.set_nonblocking(true).map_err(io)?;
        got
    }

    fn reopen(&mut self) -> Result<(), BusError> {
        self.socket = bind(&self.name, &self.own)?;
        Ok(())
    }
}

impl Drop for EmulatedBus {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.own);
    }
}
