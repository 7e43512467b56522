//! Camera calibration files as ROS `camera_calibration` and OpenCV write them (YAML:
//! `image_width`, `image_height`, `camera_matrix`, `distortion_model`,
//! `distortion_coefficients`).

use std::path::Path;

use serde::Deserialize;

use super::{Intrinsics, read_bounded, scale_intrinsics};
use crate::error::CameraError;

/// A calibration as read from its file.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// The resolution it was calibrated at, px.
    pub width: usize,
    /// The resolution it was calibrated at, px.
    pub height: usize,
    /// The camera's name in the file, if it gives one.
    pub camera_name: Option<String>,
    /// Intrinsics at `width` x `height`.
    pub intrinsics: Intrinsics,
}

#[derive(Deserialize)]
struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

#[derive(Deserialize)]
struct CalibrationFile {
    image_width: usize,
    image_height: usize,
    camera_name: Option<String>,
    camera_matrix: Matrix,
    distortion_model: Option<String>,
    distortion_coefficients: Option<Matrix>,
}

impl Calibration {
    /// Reads a calibration YAML.
    pub fn load(path: &Path) -> Result<Calibration, CameraError> {
        Calibration::parse(&read_bounded(path)?, &path.display().to_string())
    }

    /// Parses calibration YAML read from `file`. OpenCV's `FileStorage` flavour (a
    /// `%YAML:1.0` directive, `!!opencv-matrix` tags, a `dt` key) is read as well.
    pub fn parse(text: &str, file: &str) -> Result<Calibration, CameraError> {
        let err = |f: &str, m: String| CameraError::rig(file, f, m);
        // OpenCV writes `%YAML:1.0` (not YAML 1.1's `%YAML 1.1`) and a custom tag.
        let text: String = text
            .lines()
            .filter(|l| !l.trim_start().starts_with("%YAML"))
            .map(|l| l.replace("!!opencv-matrix", ""))
            .collect::<Vec<_>>()
            .join("\n");
        let raw: CalibrationFile = serde_norway::from_str(&text).map_err(|e| err("yaml", e.to_string()))?;
        for (f, v) in [("image_width", raw.image_width), ("image_height", raw.image_height)] {
            if v == 0 || v > super::MAX_SIDE {
                return Err(err(f, format!("{v} px, expected 1..={}", super::MAX_SIDE)));
            }
        }
        let k = &raw.camera_matrix;
        if (k.rows, k.cols, k.data.len()) != (3, 3, 9) {
            return Err(err(
                "camera_matrix",
                format!("{}x{} with {} values, expected 3x3 with 9", k.rows, k.cols, k.data.len()),
            ));
        }
        let [fx, skew, cx, zero_a, fy, cy, zero_b, zero_c, one] = k.data[..] else { unreachable!("9 values") };
        let good = |v: f64| v.is_finite() && v > 0.0;
        if !(good(fx) && good(fy) && cx.is_finite() && cy.is_finite()) {
            return Err(err("camera_matrix", "fx, fy must be positive and cx, cy finite".into()));
        }
        if skew != 0.0 || zero_a != 0.0 || zero_b != 0.0 || zero_c != 0.0 || one != 1.0 {
            return Err(err("camera_matrix", "expected [fx 0 cx; 0 fy cy; 0 0 1] (no skew)".into()));
        }
        let distortion = match &raw.distortion_coefficients {
            Some(d) if d.data.len() > 14 || d.rows * d.cols != d.data.len() => {
                return Err(err(
                    "distortion_coefficients",
                    format!("{} values for {}x{}", d.data.len(), d.rows, d.cols),
                ));
            }
            Some(d) if d.data.iter().any(|v| !v.is_finite()) => {
                return Err(err("distortion_coefficients", "a value is not finite".into()));
            }
            Some(d) => d.data.clone(),
            None => Vec::new(),
        };
        let distortion_model =
            raw.distortion_model.unwrap_or_else(|| if distortion.is_empty() { "none" } else { "plumb_bob" }.into());
        Ok(Calibration {
            width: raw.image_width,
            height: raw.image_height,
            camera_name: raw.camera_name,
            intrinsics: Intrinsics { fx, fy, cx, cy, distortion_model, distortion },
        })
    }

    /// Its intrinsics at `width` x `height` (scaled from the calibrated resolution).
    pub fn intrinsics_at(&self, width: usize, height: usize) -> Result<Intrinsics, String> {
        if (width, height) == (self.width, self.height) {
            return Ok(self.intrinsics.clone());
        }
        scale_intrinsics(&self.intrinsics, (self.width, self.height), (width, height))
    }
}
