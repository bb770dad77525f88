//! The error of reading and writing frames and videos: every variant names the file or frame it is
//! about. The dataset format's error (`dpdata_schemas::Error`) takes each variant as its own.

use std::path::{Path, PathBuf};

/// A `Result` whose error is [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong while decoding or encoding a frame, or driving FFmpeg over a file.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An operating-system error on a named file (or the program run on it).
    #[error("{path}: {error}")]
    Io {
        /// The file or program.
        path: PathBuf,
        /// The underlying error.
        error: std::io::Error,
    },
    /// JSON (ffprobe's report) that does not parse.
    #[error("{path}: invalid JSON: {error}")]
    Json {
        /// The file the report is about.
        path: PathBuf,
        /// The underlying error.
        error: serde_json::Error,
    },
    /// A file whose content is not what a reader requires, or that FFmpeg failed on.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where possible how to fix it.
        message: String,
    },
    /// An image that cannot be encoded or decoded.
    #[error("{context}: image: {error}")]
    Image {
        /// The feature and frame the image belongs to.
        context: String,
        /// The underlying error.
        error: image::ImageError,
    },
    /// Frames inconsistent with what they were declared to be.
    #[error("{context}: {message}")]
    Invalid {
        /// The feature, file or frame concerned.
        context: String,
        /// What is wrong.
        message: String,
    },
}

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            error: source,
        }
    }

    /// A JSON error on `path`.
    pub fn json(path: impl AsRef<Path>, source: serde_json::Error) -> Self {
        Error::Json {
            path: path.as_ref().to_path_buf(),
            error: source,
        }
    }

    /// A format error on `path`.
    pub fn format(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Error::Format {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }

    /// Frames inconsistent with their spec.
    pub fn invalid(context: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Invalid {
            context: context.into(),
            message: message.into(),
        }
    }
}
