//! Errors of the viz crate: every message names the dataset, run, entity or option at fault.

/// A viz error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading the dataset failed.
    #[error(transparent)]
    Dataset(#[from] dpdata_schemas::Error),
    /// The Rerun SDK refused to log or send something.
    #[error("rerun: {context}: {message}")]
    Rerun {
        /// What was being logged (an entity path or a sink).
        context: String,
        /// The SDK's message.
        message: String,
    },
    /// An option does not fit the dataset.
    #[error("{context}: {message}")]
    Invalid {
        /// The option or dataset.
        context: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A file operation failed.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        error: std::io::Error,
    },
}

impl Error {
    /// A Rerun SDK error while handling `context`.
    pub fn rerun(context: impl std::fmt::Display, error: impl std::fmt::Display) -> Error {
        Error::Rerun {
            context: context.to_string(),
            message: error.to_string(),
        }
    }

    /// An option or input that does not fit.
    pub fn invalid(context: impl Into<String>, message: impl Into<String>) -> Error {
        Error::Invalid {
            context: context.into(),
            message: message.into(),
        }
    }
}

/// The viz crate's result.
pub type Result<T> = std::result::Result<T, Error>;

impl From<dpdata_media::Error> for Error {
    /// A frame's or video's error, as the dataset format says it.
    fn from(error: dpdata_media::Error) -> Self {
        Error::Dataset(error.into())
    }
}
