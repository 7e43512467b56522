//! Errors of the twin: every one names the file and the field (or object) that was wrong.

use std::path::PathBuf;

/// What went wrong loading or running the twin.
#[derive(Debug, thiserror::Error)]
pub enum TwinError {
    /// A file could not be read.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        cause: std::io::Error,
    },
    /// A file did not parse (syntax, unknown field, wrong type).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (it names the line and field).
        message: String,
    },
    /// A file parsed but a value is invalid.
    #[error("{path}: {field}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted path of the field (`objects.green_cup.mass`, `joint.joint3.axis`).
        field: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A name that must exist does not (an object of a task, a camera, a scene).
    #[error("unknown {kind} `{name}`{hint}")]
    Unknown {
        /// What kind of thing (`scene`, `object`, `camera`, `arm`).
        kind: &'static str,
        /// The name given.
        name: String,
        /// Known names, as a hint.
        hint: String,
    },
}

impl TwinError {
    pub(crate) fn invalid(path: impl Into<PathBuf>, field: impl Into<String>, message: impl Into<String>) -> Self {
        TwinError::Invalid { path: path.into(), field: field.into(), message: message.into() }
    }

    pub(crate) fn unknown(kind: &'static str, name: &str, known: &[&str]) -> Self {
        let hint = if known.is_empty() { String::new() } else { format!(" (known: {})", known.join(", ")) };
        TwinError::Unknown { kind, name: name.to_string(), hint }
    }
}

/// Result with a [`TwinError`].
pub type Result<T> = std::result::Result<T, TwinError>;
