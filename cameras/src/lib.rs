//! The robot process's cameras, off the real-time path.
//!
//! - [`rig`]: the camera rig file (TOML): each camera's name, source (a V4L2 device or a
//!   GStreamer pipeline), resolution, rate, staleness budget, intrinsics (from an OpenCV
//!   / ROS `camera_calibration` YAML) and mount on the robot.
//! - [`frame`]: a captured frame (MJPEG as the camera sent it, or RGB) with its capture
//!   time on `CLOCK_MONOTONIC`, the device's own timestamp where the source gives one, its
//!   sequence number and size. Frames are shared (`Arc`), never copied per reader.
//! - [`slot`]: the newest frame of one camera, written by its capture thread and read by
//!   the 50 Hz observation and recording side without blocking (lock-free), with the
//!   camera's health (frames, errors, staleness).
//! - [`capture`]: one capture thread per camera; the GStreamer backend (`gstreamer`
//!   feature) opens `v4l2src` on the robot and any pipeline (`videotestsrc`, a file)
//!   elsewhere, and checks the format and size the source offers before the arms are
//!   enabled.
//! - [`decode`]: JPEG decode (zune-jpeg) and the resize to the policy's size
//!   (fast_image_resize), as openpi's `resize_with_pad`.
//!
//! - [`emulated`]: the emulator's side of emulated cameras (the twin's renders served as
//!   MJPEG on loopback), which the robot process captures like any other camera.
//!
//! The control tick never touches this crate.

pub mod capture;
pub mod decode;
#[cfg(feature = "gstreamer")]
pub mod emulated;
mod error;
pub mod frame;
pub mod rig;
pub mod slot;

pub use error::CameraError;
pub use frame::{Frame, PixelFormat, monotonic_ns};
pub use rig::{CameraSpec, Rig, SourceSpec};
pub use slot::{CameraFault, CameraHealth, FrameSlot};
