//! Errors of the trainer: each names the file, run folder or setting involved.

use std::path::{Path, PathBuf};

/// What can go wrong while training, sampling or serving.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed (a shape mismatch is a bug or a bad checkpoint).
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// The dataset layer failed (reading chunks, normalizers, the sample task).
    #[error(transparent)]
    Schema(#[from] dpdata_schemas::Error),
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A JSON file could not be parsed.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// A setting or an input is not usable; the message says which and how to fix it.
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Error {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// A JSON error on `path`.
    pub fn json(path: &Path, source: serde_json::Error) -> Error {
        Error::Json {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// The trainer's result type.
pub type Result<T> = std::result::Result<T, Error>;
