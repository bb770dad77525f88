//! The one error type of the dataset format: every variant names the file, key or feature it is about.

use std::path::{Path, PathBuf};

/// A `Result` whose error is [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong while reading, writing or validating a dataset or a config.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An operating-system error on a named file.
    #[error("{path}: {error}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        error: std::io::Error,
    },
    /// A JSON file that does not parse or does not have the expected shape.
    #[error("{path}: invalid JSON: {error}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        error: serde_json::Error,
    },
    /// A parquet file that cannot be read or written.
    #[error("{path}: parquet: {error}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        error: parquet::errors::ParquetError,
    },
    /// An Arrow error while building or reading a table of a named file.
    #[error("{path}: arrow: {error}")]
    Arrow {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        error: arrow::error::ArrowError,
    },
    /// A dataset file whose content is not what the format requires.
    #[error("{path}: {message}")]
    Format {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong, and where possible how to fix it.
        message: String,
    },
    /// A configuration value that is invalid.
    #[error("config key `{key}`: {message}")]
    Config {
        /// The dotted key, for example `chunks.obs_horizon`.
        key: String,
        /// What is wrong and what would fix it.
        message: String,
    },
    /// A configuration file that does not parse.
    #[error("{path}: {message}")]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// The parser's message, with a suggestion where one is known.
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
    /// A path named by a dataset's metadata that would leave the dataset (`crate::confine`).
    #[error("`{key}` names {path}: {why}")]
    Confined {
        /// The metadata key (or file) that names the path, for example `data_path`.
        key: String,
        /// The path as named, or as resolved.
        path: PathBuf,
        /// Why it is refused, with the fix where one exists.
        why: String,
    },
    /// Data that is inconsistent with its declared spec (feature widths, lengths).
    #[error("{context}: {message}")]
    Invalid {
        /// The feature, episode or input concerned.
        context: String,
        /// What is wrong.
        message: String,
    },
}

impl From<dpdata_media::Error> for Error {
    /// A frame's or video's error, as the dataset format says it (the same variant and message).
    fn from(error: dpdata_media::Error) -> Self {
        use dpdata_media::Error as Media;
        match error {
            Media::Io { path, error } => Error::Io { path, error },
            Media::Json { path, error } => Error::Json { path, error },
            Media::Format { path, message } => Error::Format { path, message },
            Media::Image { context, error } => Error::Image { context, error },
            Media::Invalid { context, message } => Error::Invalid { context, message },
        }
    }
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

    /// A parquet error on `path`.
    pub fn parquet(path: impl AsRef<Path>, source: parquet::errors::ParquetError) -> Self {
        Error::Parquet {
            path: path.as_ref().to_path_buf(),
            error: source,
        }
    }

    /// An Arrow error on `path`.
    pub fn arrow(path: impl AsRef<Path>, source: arrow::error::ArrowError) -> Self {
        Error::Arrow {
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

    /// A config error on `key`.
    pub fn config(key: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config {
            key: key.into(),
            message: message.into(),
        }
    }

    /// Data inconsistent with its spec.
    pub fn invalid(context: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Invalid {
            context: context.into(),
            message: message.into(),
        }
    }
}
