//! Listening to one arm's bus without commanding it: [`ListenOnly`] is the only handle
//! the probe has on a bus, and [`Capture`] is what it heard.

use std::io::Write;

use crate::can::{BusError, BusHealth, CanBus, Incoming};
use crate::driver::ArmFeedback;
use crate::protocol::{self, CanFrame, Message};

/// A bus the probe can read from, and send one thing on: the firmware query
/// ([`protocol::FIRMWARE_QUERY`]), which changes nothing on the arm. The bus itself is
/// private, so no code path of the probe can send an enable, a mode or a motion frame.
pub struct ListenOnly<B: CanBus> {
    bus: B,
}

impl<B: CanBus> ListenOnly<B> {
    /// Takes `bus` for listening.
    pub fn new(bus: B) -> ListenOnly<B> {
        ListenOnly { bus }
    }

    /// The interface's name.
    pub fn name(&self) -> &str {
        self.bus.name()
    }

    /// Asks the arm for its firmware text; returns the frame sent.
    pub fn query_firmware(&mut self) -> Result<CanFrame, BusError> {
        let frame = CanFrame::with_bytes(protocol::id::FIRMWARE_READ, protocol::FIRMWARE_QUERY);
        self.bus.send(&frame)?;
        self.bus.flush()?;
        Ok(frame)
    }

    /// The next item, waiting up to `timeout`.
    pub fn recv_timeout(&mut self, timeout: std::time::Duration) -> Result<Option<Incoming>, BusError> {
        self.bus.recv_timeout(timeout)
    }
}

/// How often and how regularly one kind of frame arrived.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Stream {
    /// Frames received.
    pub frames: u64,
    /// Longest time without a frame of each ID of the kind, ms: between two frames, and
    /// from the last one to the end of the window (so a stream that stopped shows).
    pub worst_gap_ms: f64,
}

/// The kinds of frame an arm (or its leader) sends, each with its own staleness budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameKind {
    /// 0x2A5..=0x2A7.
    Joints,
    /// 0x2A8.
    Gripper,
    /// 0x251..=0x256.
    MotorsFast,
    /// 0x261..=0x266.
    MotorsSlow,
    /// 0x2A1.
    ArmStatus,
    /// 0x155..=0x157 from a leader arm in teaching mode.
    Leader,
}

impl FrameKind {
    /// Every kind, in table order.
    pub const ALL: [FrameKind; 6] = [
        FrameKind::Joints,
        FrameKind::Gripper,
        FrameKind::MotorsFast,
        FrameKind::MotorsSlow,
        FrameKind::ArmStatus,
        FrameKind::Leader,
    ];

    /// The IDs of this kind.
    pub fn ids(self) -> std::ops::RangeInclusive<u16> {
        match self {
            FrameKind::Joints => 0x2A5..=0x2A7,
            FrameKind::Gripper => 0x2A8..=0x2A8,
            FrameKind::MotorsFast => 0x251..=0x256,
            FrameKind::MotorsSlow => 0x261..=0x266,
            FrameKind::ArmStatus => 0x2A1..=0x2A1,
            FrameKind::Leader => 0x155..=0x157,
        }
    }

    /// Its name in the table.
    pub fn name(self) -> &'static str {
        match self {
            FrameKind::Joints => "joints",
            FrameKind::Gripper => "gripper",
            FrameKind::MotorsFast => "motors (fast)",
            FrameKind::MotorsSlow => "motors (status)",
            FrameKind::ArmStatus => "arm status",
            FrameKind::Leader => "leader",
        }
    }
}

/// Everything heard on one arm's bus in the window.
#[derive(Clone, Debug, Default)]
pub struct Capture {
    /// The decoded feedback, as the driver keeps it (times in ns from the window's start).
    pub feedback: ArmFeedback,
    /// Data frames received.
    pub frames: u64,
    /// Frames with IDs the protocol does not use.
    pub unknown: u64,
    /// Known frames that did not decode.
    pub malformed: u64,
    /// Error frames received.
    pub error_frames: u64,
    /// The worst controller state the error frames reported.
    pub worst_health: Option<BusHealth>,
    /// Receive errors of the bus.
    pub receive_errors: u64,
    /// The firmware text received, as it came (pieces joined).
    pub firmware_text: Vec<u8>,
    /// Whether the firmware query could be sent (`Err`: why not).
    pub query_sent: Option<Result<(), String>>,
    /// Per ID: frames, the last receive time and the worst gap so far (ns from the
    /// window's start).
    times: std::collections::BTreeMap<u16, IdTimes>,
    /// Length of the window, ns.
    window_ns: u64,
}

/// Receive statistics of one ID.
#[derive(Clone, Copy, Debug, Default)]
struct IdTimes {
    frames: u64,
    last_ns: u64,
    worst_gap_ns: u64,
}

/// Longest firmware text kept, bytes (a peer that sends more is cut off, not stored).
pub const MAX_FIRMWARE_TEXT: usize = 256;

impl Capture {
    /// Files one item received `at_ns` after the window's start.
    pub fn file(&mut self, item: Incoming, at_ns: u64) {
        match item {
            Incoming::Data(frame) => {
                self.frames += 1;
                let id = frame.id();
                let t = self.times.entry(id).or_insert(IdTimes { frames: 0, last_ns: at_ns, worst_gap_ns: 0 });
                t.frames += 1;
                t.worst_gap_ns = t.worst_gap_ns.max(at_ns.saturating_sub(t.last_ns));
                t.last_ns = at_ns;
                match protocol::decode(&frame) {
                    Ok(Some(Message::FirmwareRead { data, len })) => {
                        let room = MAX_FIRMWARE_TEXT.saturating_sub(self.firmware_text.len());
                        self.firmware_text.extend(data.iter().take(usize::from(len.min(8)).min(room)));
                    }
                    // Nanoseconds from 1 so that "never" (0) stays distinct.
                    Ok(Some(m)) => self.feedback.apply(&m, at_ns + 1),
                    Ok(None) => self.unknown += 1,
                    Err(_) => self.malformed += 1,
                }
            }
            Incoming::Error(report) => {
                self.error_frames += 1;
                if let Some(h) = report.health() {
                    self.worst_health = Some(self.worst_health.map_or(h, |w| w.max(h)));
                }
            }
        }
    }

    /// Closes the window at `window_ns` after its start.
    pub fn close(&mut self, window_ns: u64) {
        self.window_ns = window_ns;
    }

    /// The window's length, s.
    pub fn window_s(&self) -> f64 {
        self.window_ns as f64 * 1e-9
    }

    /// How the frames of `kind` arrived: every ID of the kind counts, and an ID never
    /// heard has no stream at all (`None`).
    pub fn stream(&self, kind: FrameKind) -> Option<Stream> {
        let mut out = Stream::default();
        for id in kind.ids() {
            let t = self.times.get(&id)?;
            let tail = self.window_ns.saturating_sub(t.last_ns);
            out.worst_gap_ms = out.worst_gap_ms.max(t.worst_gap_ns.max(tail) as f64 * 1e-6);
            out.frames += t.frames;
        }
        Some(out)
    }

    /// The rate of each ID of `kind` over the window, Hz, from its stream `s`.
    pub fn rate_hz(&self, kind: FrameKind, s: &Stream) -> f64 {
        s.frames as f64 / kind.ids().count() as f64 / self.window_s().max(1e-9)
    }

    /// Frames of `kind` heard at all (some IDs may be missing).
    pub fn heard(&self, kind: FrameKind) -> bool {
        kind.ids().any(|id| self.times.contains_key(&id))
    }

    /// The firmware version in the text (`S-V` and the 5 bytes after it, as the vendor
    /// SDK reads it), if it came.
    pub fn firmware_version(&self) -> Option<String> {
        let text = &self.firmware_text;
        let start = text.windows(3).position(|w| w == b"S-V")?;
        let end = (start + 8).min(text.len());
        let version: String = text[start..end].iter().map(|&b| b as char).filter(|c| c.is_ascii_graphic()).collect();
        (version.len() > 3).then_some(version)
    }
}

/// Writes `frames` (receive time from the Unix epoch, s; interface; frame) as a candump
/// log (`candump -L`), which [`crate::can::candump::parse`] and can-utils read back.
pub fn write_candump(out: &mut impl Write, frames: &[(f64, String, CanFrame)]) -> std::io::Result<()> {
    for (t, iface, frame) in frames {
        let data: String = frame.data().iter().map(|b| format!("{b:02X}")).collect();
        writeln!(out, "({t:.6}) {iface} {:03X}#{data}", frame.id())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::ErrorReport;

    fn data(id: u16, bytes: &[u8]) -> Incoming {
        Incoming::Data(CanFrame::new(id, bytes))
    }

    #[test]
    fn gaps_count_the_silence_after_the_last_frame_and_every_id_of_a_kind() {
        let mut c = Capture::default();
        for t in [0u64, 4, 8, 12] {
            for id in 0x2A5..=0x2A7 {
                c.file(data(id, &[0; 8]), t * 1_000_000);
            }
        }
        // One ID of the kind stops early: the kind's gap is its silence to the window's end.
        c.file(data(0x2A8, &[0; 8]), 0);
        c.close(40_000_000);
        let joints = c.stream(FrameKind::Joints).unwrap();
        assert_eq!(joints.frames, 12);
        assert!((joints.worst_gap_ms - 28.0).abs() < 1e-9, "{joints:?}");
        assert!((c.stream(FrameKind::Gripper).unwrap().worst_gap_ms - 40.0).abs() < 1e-9);
        // A kind with one of its IDs never heard has no stream, but was heard.
        c.file(data(0x251, &[0; 8]), 1_000_000);
        assert!(c.stream(FrameKind::MotorsFast).is_none() && c.heard(FrameKind::MotorsFast));
        assert!(!c.heard(FrameKind::Leader));
    }

    #[test]
    fn the_firmware_text_joins_across_frames_and_stays_bounded() {
        let mut c = Capture::default();
        c.file(data(0x4AF, b"xx FW S-"), 0);
        assert_eq!(c.firmware_version(), None);
        c.file(data(0x4AF, b"V1.6-3\0\0"), 1);
        assert_eq!(c.firmware_version().as_deref(), Some("S-V1.6-3"));
        for _ in 0..1000 {
            c.file(data(0x4AF, b"flooding"), 2);
        }
        assert_eq!(c.firmware_text.len(), MAX_FIRMWARE_TEXT);
        // Bad frames and error reports are counted, never filed as feedback.
        c.file(data(0x2A5, &[1, 2]), 3);
        c.file(Incoming::Error(ErrorReport::PASSIVE), 4);
        c.file(Incoming::Error(ErrorReport::RESTARTED), 5);
        assert_eq!((c.malformed, c.error_frames), (1, 2));
        assert_eq!(c.worst_health, Some(BusHealth::Passive));
        assert!(!c.feedback.has_joints());
    }
}
