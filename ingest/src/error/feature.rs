//! Why a log's features cannot be built from its messages: every variant names the feature.

use std::collections::BTreeMap;

use crate::message::MessageError;

/// A feature that a log's messages cannot give.
#[derive(Debug, thiserror::Error)]
pub enum FeatureError {
    /// The feature's topic is not in the file.
    #[error("features.\"{feature}\": topic {topic} is not in the file (it has {topics:?})")]
    TopicMissing {
        /// The feature.
        feature: String,
        /// Its topic.
        topic: String,
        /// The topics the file has.
        topics: Vec<String>,
    },
    /// No message of the feature's topic decoded.
    #[error("features.\"{feature}\": none of the {messages} messages on {topic} could be decoded: {skipped:?}")]
    Undecoded {
        /// The feature.
        feature: String,
        /// Its topic.
        topic: String,
        /// Messages on the topic.
        messages: u64,
        /// Why they were skipped, with counts.
        skipped: BTreeMap<String, u64>,
    },
    /// A `dims` entry past the values the fields give.
    #[error("features.\"{feature}\": dim {dim} is out of range: the fields of {topic} give {width} values")]
    DimOutOfRange {
        /// The feature.
        feature: String,
        /// The dim asked for.
        dim: usize,
        /// The topic.
        topic: String,
        /// Values its fields give.
        width: usize,
    },
    /// `names` of another length than the feature's values.
    #[error("features.\"{feature}\".names has {names} names for {dims} values")]
    Names {
        /// The feature.
        feature: String,
        /// Names given.
        names: usize,
        /// Values the feature has.
        dims: usize,
    },
    /// A feature that a derived feature reads is not a vector feature.
    #[error("`{0}` is not a vector feature")]
    NotVector(String),
    /// A camera frame that cannot be made RGB.
    #[error("features.\"{feature}\": {error}")]
    Image {
        /// The feature.
        feature: String,
        /// Why.
        error: MessageError,
    },
    /// Encoding a frame (PNG or JPEG) failed.
    #[error(transparent)]
    Encode(#[from] dpdata_media::Error),
}
