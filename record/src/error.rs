//! Errors of recording and dataset tools; every one names the file.

use std::path::PathBuf;

/// What went wrong.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A file could not be read or written (a full disk shows here).
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        cause: std::io::Error,
    },
    /// A file is not what a LeRobot v3.0 dataset holds there.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An episode handed to the writer is unusable.
    #[error("episode: {0}")]
    BadEpisode(String),
}

impl RecordError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        RecordError::Io { path: path.into(), cause: source }
    }

    pub(crate) fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        RecordError::Invalid { path: path.into(), message: message.into() }
    }
}

/// Result with a [`RecordError`].
pub type Result<T> = std::result::Result<T, RecordError>;
