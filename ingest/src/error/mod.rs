//! Errors of ingest: the dataset format's, plus input files that cannot be read as their kind.

mod feature;

use std::path::PathBuf;

pub use feature::FeatureError;

/// A `Result` whose error is [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong during ingest.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing the dataset format failed.
    #[error(transparent)]
    Dataset(#[from] dpdata_schemas::Error),
    /// An input that is not what its kind requires.
    #[error("{path}: {message}")]
    Input {
        /// The input file or folder.
        path: PathBuf,
        /// What is wrong and what would fix it.
        message: String,
    },
    /// A log whose messages cannot give a configured feature.
    #[error("{path}: {error}")]
    Feature {
        /// The log file.
        path: PathBuf,
        /// The feature and why.
        error: FeatureError,
    },
    /// The temporary file the input reports are kept in could not be written or read back.
    #[error("the temporary file of the input reports (in {dir}): {0}", dir = std::env::temp_dir().display())]
    ReportSpill(std::io::Error),
}

impl Error {
    /// An input error on `path`.
    pub fn input(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Input {
            path: path.into(),
            message: message.into(),
        }
    }
}

impl From<dpdata_media::Error> for Error {
    /// A frame's or video's error, as the dataset format says it.
    fn from(error: dpdata_media::Error) -> Self {
        Error::Dataset(error.into())
    }
}
