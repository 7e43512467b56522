//! A captured frame and the clock it is stamped on.

use std::sync::Arc;

/// How a frame's bytes are laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelFormat {
    /// RGB, 3 bytes per pixel, row-major from the top-left, no row padding.
    Rgb8,
    /// One JPEG image (a UVC camera's MJPEG frame, as it sent it).
    Jpeg,
}

/// One frame of one camera, as its capture thread stored it.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Index of the camera in its rig.
    pub camera: usize,
    /// Sequence number: 0 for the camera's first frame, +1 per frame captured (a gap is
    /// a frame the source or the pipeline dropped).
    pub seq: u64,
    /// When the capture thread received it, `CLOCK_MONOTONIC`, ns.
    pub capture_ns: u64,
    /// The source's own timestamp of the frame on `CLOCK_MONOTONIC`, ns, where it gives
    /// one (V4L2 buffers carry the driver's capture time; `None` otherwise).
    pub device_ns: Option<u64>,
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// How `data` is laid out.
    pub format: PixelFormat,
    /// The bytes, shared by every reader.
    pub data: Arc<[u8]>,
}

impl Frame {
    /// The best estimate of when the image was taken, ns: the device's time where it
    /// gives one, the capture thread's otherwise.
    pub fn taken_ns(&self) -> u64 {
        self.device_ns.unwrap_or(self.capture_ns)
    }

    /// Its age at `now_ns` (`CLOCK_MONOTONIC`), ns (0 for a time before it was taken).
    pub fn age_ns(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.taken_ns())
    }
}

/// `CLOCK_MONOTONIC` now, ns: the clock the control loop's pacer and the V4L2 drivers use.
pub use control::pacer::monotonic_now_ns as monotonic_ns;
