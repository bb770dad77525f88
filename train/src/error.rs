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
    /// A checkpoint or run file that cannot be used (another model's, damaged, unreadable).
    #[error("{}: {reason}", path.display())]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A dataset the run cannot train on as asked.
    #[error("{}: {reason}", path.display())]
    Dataset {
        /// The dataset folder.
        path: PathBuf,
        /// Why, and what to change.
        reason: String,
    },
    /// `--resume` of a run folder that the request does not continue.
    #[error("{}: {reason}", run.display())]
    Resume {
        /// The run folder.
        run: PathBuf,
        /// Why, naming the flag.
        reason: String,
    },
    /// The loss stopped being a number.
    #[error("training diverged at step {step} (loss {loss}); lower --lr")]
    Diverged {
        /// The step.
        step: usize,
        /// Its loss.
        loss: f64,
    },
    /// A setting or an input is not usable; the message says which and how to fix it.
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    /// A checkpoint error on `path`.
    pub fn checkpoint(path: &Path, reason: impl Into<String>) -> Error {
        Error::Checkpoint {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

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
