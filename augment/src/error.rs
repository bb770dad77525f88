//! Errors of augment: the dataset format's, a step that cannot apply to the dataset, a validator that
//! cannot run.

/// A `Result` whose error is [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong during an augment.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing the dataset format failed.
    #[error(transparent)]
    Dataset(#[from] dpdata_schemas::Error),
    /// A step of the augment config that does not fit the dataset (a missing feature or dim, a camera
    /// without a map, erasing without images).
    #[error("steps[{step}] ({kind}), key `{key}`: {message}")]
    Step {
        /// The step's index in the config.
        step: usize,
        /// The step's kind.
        kind: &'static str,
        /// The key concerned.
        key: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A simulator that cannot validate (not installed, or the dataset does not match it).
    #[error("--validate {validator}: {message}")]
    Validator {
        /// The validator's name.
        validator: &'static str,
        /// What is wrong and how to fix it.
        message: String,
    },
}

impl Error {
    /// A validator error.
    pub fn validator(validator: &'static str, message: impl Into<String>) -> Self {
        Error::Validator {
            validator,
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
