//! The camera rig file: which cameras a station has, where their frames come from, and
//! the camera model (intrinsics, mount) the twin renders with, so sim and real images
//! come from the same cameras.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::CameraError;
use crate::frame::PixelFormat;

mod calibration;

pub use calibration::Calibration;

/// The default rig (ALOHA's three cameras at 480 x 640, 30 Hz), as shipped in
/// `cameras/rigs/aloha.toml`.
pub const DEFAULT_RIG_TOML: &str = include_str!("../rigs/aloha.toml");

/// Largest image side a rig may ask for, px.
pub const MAX_SIDE: usize = 4096;
/// Most cameras in one rig.
pub const MAX_CAMERAS: usize = 16;

/// Where a camera's frames come from.
#[derive(Clone, Debug, PartialEq)]
pub enum SourceSpec {
    /// A V4L2 device (UVC webcams; Orbbec and RealSense colour streams), in the format it
    /// sends: MJPEG frames are kept as the camera encoded them, YUYV is converted to RGB.
    Device {
        /// The device node (`/dev/video0`, or a udev name such as `/dev/CAM_HIGH`).
        path: PathBuf,
        /// What the camera is asked to send.
        format: DeviceFormat,
    },
    /// A GStreamer pipeline (`gst-launch-1.0` syntax) whose last element gives frames in
    /// `format` at the rig's size and rate: any source without a device (`videotestsrc`,
    /// a file, RTSP).
    Pipeline {
        /// The pipeline, without the sink (the capture thread appends its own).
        description: String,
        /// What the pipeline's last element gives.
        format: PixelFormat,
    },
    /// The emulator's rendering of the twin's cameras (`firmware-host emulate`).
    Emulated,
}

/// The formats asked of a V4L2 device.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceFormat {
    /// Motion JPEG (what UVC cameras send at 640 x 480 x 30 Hz over USB 2).
    Mjpeg,
    /// Packed YUV 4:2:2.
    Yuyv,
}

/// A pinhole camera's intrinsics at the rig's resolution, px, with its lens distortion.
#[derive(Clone, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, px.
    pub fx: f64,
    /// Focal length along y, px.
    pub fy: f64,
    /// Principal point, px from the left edge.
    pub cx: f64,
    /// Principal point, px from the top edge.
    pub cy: f64,
    /// Distortion model (`plumb_bob`, `rational_polynomial`, `equidistant`; `none` for an
    /// ideal pinhole).
    pub distortion_model: String,
    /// Its coefficients, as the calibration gave them.
    pub distortion: Vec<f64>,
}

impl Intrinsics {
    /// The vertical field of view, rad.
    pub fn fov_y(&self, height: usize) -> f64 {
        2.0 * (height as f64 / 2.0 / self.fy).atan()
    }
}

/// Which arm a wrist camera rides on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WristArm {
    /// The left arm (joints 0..7).
    Left,
    /// The right arm (joints 7..14).
    Right,
}

/// Where a camera sits. Camera axes are OpenCV's (x right, y down, z forward).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Mount {
    /// Fixed in the world frame (z up, table top at z = 0): at `eye`, looking at
    /// `look_at`, m, with the image's x axis horizontal.
    World {
        /// Optical centre, m.
        eye: [f64; 3],
        /// A point on the optical axis, m.
        look_at: [f64; 3],
    },
    /// On an arm's tool frame: the camera's pose in it, `xyz` m and roll-pitch-yaw rad
    /// (R = Rz(yaw) Ry(pitch) Rx(roll)).
    Wrist {
        /// Which arm.
        arm: WristArm,
        /// Position in the tool frame, m.
        xyz: [f64; 3],
        /// Orientation in the tool frame, rad.
        rpy: [f64; 3],
    },
}

/// One camera of the rig, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSpec {
    /// Its name in observations and datasets (`cam_high`, `cam_left_wrist`, ...).
    pub name: String,
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Frames per second the source is asked for.
    pub fps: u32,
    /// Where its frames come from.
    pub source: SourceSpec,
    /// A newest frame older than this is a camera fault, ns.
    pub stale_after_ns: u64,
    /// Its intrinsics at `width` x `height`.
    pub intrinsics: Intrinsics,
    /// Where it sits.
    pub mount: Mount,
}

impl CameraSpec {
    /// The interval between frames at the asked rate, ns.
    pub fn frame_interval_ns(&self) -> u64 {
        1_000_000_000 / u64::from(self.fps.max(1))
    }
}

/// A station's cameras, in the order observations and datasets list them.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    /// The cameras.
    pub cameras: Vec<CameraSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    camera: Vec<CameraEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraEntry {
    name: String,
    width: usize,
    height: usize,
    fps: u32,
    device: Option<PathBuf>,
    pipeline: Option<String>,
    #[serde(default)]
    emulated: bool,
    format: Option<String>,
    stale_after_ms: f64,
    calibration: Option<PathBuf>,
    fov_y_deg: Option<f64>,
    mount: Mount,
}

impl Rig {
    /// The default rig (`cameras/rigs/aloha.toml`).
    pub fn aloha_default() -> Rig {
        Rig::parse(DEFAULT_RIG_TOML, "<default rig>", Path::new("."))
            .unwrap_or_else(|e| unreachable!("the shipped rig parses (a test checks it): {e}"))
    }

    /// Reads and validates a rig file; calibration files are relative to its folder.
    pub fn load(path: &Path) -> Result<Rig, CameraError> {
        let text = read_bounded(path)?;
        Rig::parse(&text, &path.display().to_string(), path.parent().unwrap_or(Path::new(".")))
    }

    /// Parses and validates rig TOML read from `file`, resolving calibration files
    /// against `dir`.
    pub fn parse(text: &str, file: &str, dir: &Path) -> Result<Rig, CameraError> {
        let raw: RigFile = toml::from_str(text).map_err(|e| CameraError::rig(file, "toml", e.to_string()))?;
        if raw.camera.is_empty() || raw.camera.len() > MAX_CAMERAS {
            return Err(CameraError::rig(
                file,
                "camera",
                format!("{} cameras, expected 1..={MAX_CAMERAS}", raw.camera.len()),
            ));
        }
        let mut cameras = Vec::with_capacity(raw.camera.len());
        for (i, entry) in raw.camera.into_iter().enumerate() {
            let field = |f: &str| format!("camera[{i}].{f}");
            if cameras.iter().any(|c: &CameraSpec| c.name == entry.name) {
                return Err(CameraError::rig(file, field("name"), format!("`{}` is named twice", entry.name)));
            }
            cameras.push(entry.validate(file, dir, &field)?);
        }
        Ok(Rig { cameras })
    }
}

impl CameraEntry {
    fn validate(self, file: &str, dir: &Path, field: &dyn Fn(&str) -> String) -> Result<CameraSpec, CameraError> {
        let err = |f: &str, m: String| CameraError::rig(file, field(f), m);
        if self.name.is_empty()
            || self.name.len() > 64
            || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(err("name", format!("`{}`: 1..=64 letters, digits or `_`", self.name)));
        }
        for (f, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > MAX_SIDE {
                return Err(err(f, format!("{v} px, expected 1..={MAX_SIDE}")));
            }
        }
        if self.fps == 0 || self.fps > 240 {
            return Err(err("fps", format!("{}, expected 1..=240", self.fps)));
        }
        if !(self.stale_after_ms.is_finite() && self.stale_after_ms > 0.0 && self.stale_after_ms <= 10_000.0) {
            return Err(err("stale_after_ms", format!("{}, expected (0, 10000] ms", self.stale_after_ms)));
        }
        let source = self.source(&err)?;
        let intrinsics = match (&self.calibration, self.fov_y_deg) {
            (Some(path), None) => {
                let path = dir.join(path);
                let cal = Calibration::load(&path)?;
                cal.intrinsics_at(self.width, self.height)
                    .map_err(|m| CameraError::rig(&path.display().to_string(), "image_width/image_height", m))?
            }
            (None, Some(deg)) if deg.is_finite() && deg > 0.0 && deg < 170.0 => {
                let f = self.height as f64 / 2.0 / (deg.to_radians() / 2.0).tan();
                Intrinsics {
                    fx: f,
                    fy: f,
                    cx: self.width as f64 / 2.0,
                    cy: self.height as f64 / 2.0,
                    distortion_model: "none".into(),
                    distortion: Vec::new(),
                }
            }
            (None, Some(deg)) => return Err(err("fov_y_deg", format!("{deg}, expected (0, 170) deg"))),
            _ => return Err(err("calibration", "give exactly one of `calibration` and `fov_y_deg`".into())),
        };
        check_mount(&self.mount).map_err(|m| err("mount", m))?;
        Ok(CameraSpec {
            name: self.name,
            width: self.width,
            height: self.height,
            fps: self.fps,
            source,
            stale_after_ns: (self.stale_after_ms * 1e6) as u64,
            intrinsics,
            mount: self.mount,
        })
    }

    fn source(&self, err: &dyn Fn(&str, String) -> CameraError) -> Result<SourceSpec, CameraError> {
        let format = self.format.as_deref();
        match (&self.device, &self.pipeline, self.emulated) {
            (Some(path), None, false) => {
                let format = match format {
                    Some("mjpeg") => DeviceFormat::Mjpeg,
                    Some("yuyv") => DeviceFormat::Yuyv,
                    f => return Err(err("format", format!("{f:?}: a device sends \"mjpeg\" or \"yuyv\""))),
                };
                Ok(SourceSpec::Device { path: path.clone(), format })
            }
            (None, Some(description), false) => {
                let format = match format {
                    None | Some("rgb") => PixelFormat::Rgb8,
                    Some("jpeg") => PixelFormat::Jpeg,
                    Some(f) => return Err(err("format", format!("`{f}`: a pipeline gives \"rgb\" or \"jpeg\""))),
                };
                if description.trim().is_empty() || description.len() > 4096 {
                    return Err(err("pipeline", "empty or longer than 4096 bytes".into()));
                }
                Ok(SourceSpec::Pipeline { description: description.clone(), format })
            }
            (None, None, true) if format.is_none() => Ok(SourceSpec::Emulated),
            (None, None, true) => Err(err("format", "an emulated camera takes no format".into())),
            _ => Err(err("device", "give exactly one of `device`, `pipeline` and `emulated = true`".into())),
        }
    }
}

fn check_mount(mount: &Mount) -> Result<(), String> {
    let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite() && x.abs() < 100.0);
    match mount {
        Mount::World { eye, look_at } => {
            if !finite(eye) || !finite(look_at) {
                return Err("eye and look_at must be finite, within 100 m".into());
            }
            let d = [look_at[0] - eye[0], look_at[1] - eye[1], look_at[2] - eye[2]];
            let (len, horizontal) = ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(), d[0].hypot(d[1]));
            if len < 1e-3 || horizontal < 1e-6 * len {
                return Err("look_at must differ from eye and not be straight above or below it".into());
            }
            Ok(())
        }
        Mount::Wrist { xyz, rpy, .. } => {
            if !finite(xyz) || !finite(rpy) {
                return Err("xyz and rpy must be finite".into());
            }
            Ok(())
        }
    }
}

/// Intrinsics calibrated at `from` (width, height) px, at `to`: the same lens, scaled;
/// refused when the aspect ratio differs (a crop, which a scale cannot express).
pub(crate) fn scale_intrinsics(k: &Intrinsics, from: (usize, usize), to: (usize, usize)) -> Result<Intrinsics, String> {
    let (sx, sy) = (to.0 as f64 / from.0 as f64, to.1 as f64 / from.1 as f64);
    if (sx / sy - 1.0).abs() > 0.01 {
        return Err(format!(
            "{}x{} px cannot be scaled to {}x{} px: the aspect ratio differs",
            from.0, from.1, to.0, to.1
        ));
    }
    // Pixel centres: a scale maps pixel edges, so (c + 0.5) scales.
    Ok(Intrinsics {
        fx: k.fx * sx,
        fy: k.fy * sy,
        cx: (k.cx + 0.5) * sx - 0.5,
        cy: (k.cy + 0.5) * sy - 0.5,
        distortion_model: k.distortion_model.clone(),
        distortion: k.distortion.clone(),
    })
}

/// Reads a small text file (a rig or calibration: at most 1 MiB).
pub(crate) fn read_bounded(path: &Path) -> Result<String, CameraError> {
    let io = |source| CameraError::Io { path: path.display().to_string(), source };
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > 1 << 20 {
        return Err(CameraError::rig(&path.display().to_string(), "<file>", format!("{len} bytes, at most 1 MiB")));
    }
    std::fs::read_to_string(path).map_err(io)
}
