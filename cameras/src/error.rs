//! What goes wrong with a camera.

/// A camera error; each names the camera or file it is about.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The rig file or a calibration file is malformed or out of range.
    #[error("{file}: {field}: {message}")]
    Rig {
        /// The file.
        file: String,
        /// The field, as written in the file (`camera[0].width`).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A camera could not be opened, or does not offer what the rig asks for.
    #[error("camera {camera}: {message}")]
    Open {
        /// The camera's name.
        camera: String,
        /// What failed, with what the device offers where it says.
        message: String,
    },
    /// A frame could not be decoded or resized.
    #[error("camera {camera}: frame {seq}: {message}")]
    Decode {
        /// The camera's name.
        camera: String,
        /// The frame's sequence number.
        seq: u64,
        /// Why.
        message: String,
    },
}

impl CameraError {
    pub(crate) fn rig(file: &str, field: impl Into<String>, message: impl Into<String>) -> CameraError {
        CameraError::Rig { file: file.to_string(), field: field.into(), message: message.into() }
    }
}
