//! The newest frame of one camera: written by its capture thread, read without
//! blocking by the 50 Hz side (observations, recording, the live view).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use arc_swap::ArcSwapOption;

use crate::frame::Frame;

/// One camera's newest frame and health. Lock-free on both sides: the writer swaps in
/// a new `Arc<Frame>`, a reader takes a reference count on the one it finds.
#[derive(Debug)]
pub struct FrameSlot {
    name: String,
    newest: ArcSwapOption<Frame>,
    frames: AtomicU64,
    gaps: AtomicU64,
    stopped: AtomicBool,
    error: ArcSwapOption<String>,
}

/// What a camera has done so far.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct CameraHealth {
    /// The camera's name.
    pub name: String,
    /// Frames stored.
    pub frames: u64,
    /// Frames the source skipped (gaps in its sequence numbers).
    pub gaps: u64,
    /// Whether its capture thread has ended (end of stream, an error, a stop).
    pub stopped: bool,
    /// The error that ended it, if one did.
    pub error: Option<String>,
}

impl FrameSlot {
    /// An empty slot for camera `name`.
    pub fn new(name: &str) -> Arc<FrameSlot> {
        Arc::new(FrameSlot {
            name: name.to_string(),
            newest: ArcSwapOption::empty(),
            frames: AtomicU64::new(0),
            gaps: AtomicU64::new(0),
            stopped: AtomicBool::new(false),
            error: ArcSwapOption::empty(),
        })
    }

    /// The camera's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Stores `frame` as the newest (the capture thread).
    pub fn store(&self, frame: Frame) {
        let seq = frame.seq;
        if let Some(previous) = self.newest.swap(Some(Arc::new(frame))) {
            self.gaps.fetch_add(seq.saturating_sub(previous.seq + 1), Ordering::Relaxed);
        }
        self.frames.fetch_add(1, Ordering::Release);
    }

    /// The newest frame, if any has arrived (shared, not copied).
    pub fn latest(&self) -> Option<Arc<Frame>> {
        self.newest.load_full()
    }

    /// Marks the capture as ended, with the error that ended it (the capture thread);
    /// the first error given is the one kept.
    pub fn stop(&self, error: Option<String>) {
        if let Some(e) = error {
            let _ = self.error.compare_and_swap(&None::<Arc<String>>, Some(Arc::new(e)));
        }
        self.stopped.store(true, Ordering::Release);
    }

    /// Whether its capture thread has ended.
    pub fn is_stopped(&self) -> bool {
        self.stopped.load(Ordering::Acquire)
    }

    /// What the camera has done so far.
    pub fn health(&self) -> CameraHealth {
        CameraHealth {
            name: self.name.clone(),
            frames: self.frames.load(Ordering::Acquire),
            gaps: self.gaps.load(Ordering::Relaxed),
            stopped: self.is_stopped(),
            error: self.error.load_full().map(|e| e.to_string()),
        }
    }
}

/// Why a camera's newest frame cannot be used.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum CameraFault {
    /// No frame has arrived yet.
    NoFrame {
        /// The camera.
        camera: String,
    },
    /// The newest frame is older than the camera's budget.
    Stale {
        /// The camera.
        camera: String,
        /// Its age, ms.
        age_ms: u64,
        /// The budget, ms.
        budget_ms: u64,
    },
    /// The capture ended (unplugged, a pipeline error, end of stream).
    Stopped {
        /// The camera.
        camera: String,
        /// What ended it.
        error: String,
    },
}

impl std::fmt::Display for CameraFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CameraFault::NoFrame { camera } => write!(f, "camera {camera}: no frame yet"),
            CameraFault::Stale { camera, age_ms, budget_ms } => {
                write!(f, "camera {camera}: newest frame {age_ms} ms old (budget {budget_ms} ms)")
            }
            CameraFault::Stopped { camera, error } => write!(f, "camera {camera}: stopped: {error}"),
        }
    }
}

impl FrameSlot {
    /// The newest frame if it is usable at `now_ns` (`CLOCK_MONOTONIC`): one has arrived,
    /// the capture runs, and it is at most `budget_ns` old.
    pub fn fresh(&self, now_ns: u64, budget_ns: u64) -> Result<Arc<Frame>, CameraFault> {
        let camera = || self.name.clone();
        if self.is_stopped() {
            let error = self.error.load_full().map_or_else(|| "capture ended".into(), |e| e.to_string());
            return Err(CameraFault::Stopped { camera: camera(), error });
        }
        let frame = self.latest().ok_or_else(|| CameraFault::NoFrame { camera: camera() })?;
        let age = frame.age_ns(now_ns);
        if age > budget_ns {
            return Err(CameraFault::Stale {
                camera: camera(),
                age_ms: age / 1_000_000,
                budget_ms: budget_ns / 1_000_000,
            });
        }
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::PixelFormat;

    fn frame(seq: u64) -> Frame {
        Frame {
            camera: 0,
            seq,
            capture_ns: 1000 + seq,
            device_ns: None,
            width: 2,
            height: 1,
            format: PixelFormat::Rgb8,
            data: Arc::from(vec![seq as u8; 6]),
        }
    }

    #[test]
    fn readers_share_the_newest_frame_and_gaps_are_counted() {
        let slot = FrameSlot::new("cam_high");
        assert!(slot.latest().is_none());
        slot.store(frame(0));
        let held = slot.latest().unwrap();
        slot.store(frame(1));
        slot.store(frame(4));
        let (a, b) = (slot.latest().unwrap(), slot.latest().unwrap());
        assert!(Arc::ptr_eq(&a.data, &b.data), "two readers see the same bytes");
        assert_eq!((a.seq, held.seq, held.data[0]), (4, 0, 0), "an older frame a reader holds stays valid");
        let h = slot.health();
        assert_eq!((h.frames, h.gaps, h.stopped), (3, 2, false));
        assert!(slot.fresh(1004, 0).is_ok());
        assert!(matches!(slot.fresh(2_000_000_000, 1_000_000), Err(CameraFault::Stale { age_ms: 1999, .. })));
        slot.stop(Some("pipeline error".into()));
        assert!(matches!(slot.fresh(1004, 10), Err(CameraFault::Stopped { .. })));
        assert_eq!(slot.health().error.as_deref(), Some("pipeline error"));
        assert!(slot.is_stopped());
    }

    #[test]
    fn a_reader_never_waits_for_a_writer() {
        let slot = FrameSlot::new("cam_high");
        let writer = {
            let slot = slot.clone();
            std::thread::spawn(move || (0..20_000).for_each(|s| slot.store(frame(s))))
        };
        let mut last = 0;
        while !writer.is_finished() {
            if let Some(f) = slot.latest() {
                assert!(f.seq >= last, "frames never go back in time");
                assert_eq!(f.data[0], f.seq as u8, "a frame is never torn");
                last = f.seq;
            }
        }
        writer.join().unwrap();
        assert_eq!(slot.health().frames, 20_000);
    }
}
