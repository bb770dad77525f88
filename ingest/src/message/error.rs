//! Why a channel's messages cannot be decoded, or why one message gave no numbers.

use super::wire::WireError;

/// A message decoding error. Callers add the topic and file; the variants carry the field path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MessageError {
    /// The channel's encoding or schema is one dpdata does not decode (what it is, and what is).
    #[error("{0}")]
    Unsupported(String),
    /// A field path that does not parse.
    #[error("field path `{path}`: {reason}")]
    PathSyntax {
        /// The path as written.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A field path that the message type does not have as numbers.
    #[error("`{path}`: {reason}")]
    PathNotInType {
        /// The path.
        path: String,
        /// What the type has instead.
        reason: String,
    },
    /// A message whose values do not hold what a path takes (an index past its array, a name not
    /// in its list, a string where a number should be).
    #[error("`{path}`: {reason}")]
    PathNotInMessage {
        /// The path.
        path: String,
        /// What the message has instead.
        reason: String,
    },
    /// The message's bytes do not decode as its type.
    #[error(transparent)]
    Wire(#[from] WireError),
    /// A JSON message that does not parse.
    #[error("invalid JSON: {0}")]
    Json(String),
    /// An image message whose pixels cannot be made RGB.
    #[error("{0}")]
    Image(String),
}
