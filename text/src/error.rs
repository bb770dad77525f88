//! Errors of the text encoders: each names the folder, file or instruction involved.

use std::path::PathBuf;

/// What can go wrong while opening an encoder or embedding an instruction.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The encoder's folder or one of its files is not there.
    #[error("text encoder `{id}`: {} not found (expected weights sha256 {sha256}); {install}", path.display())]
    Missing {
        /// The encoder's id.
        id: &'static str,
        /// The file or folder looked for.
        path: PathBuf,
        /// The sha256 its weights must have.
        sha256: &'static str,
        /// How to install it.
        install: String,
    },
    /// A weights file whose sha256 is not the pinned one: another model, or a damaged install.
    #[error("text encoder `{id}`: {} has sha256 {found}, expected {expected}; {install}", path.display())]
    Mismatch {
        /// The encoder's id.
        id: &'static str,
        /// The weights file.
        path: PathBuf,
        /// Its sha256.
        found: String,
        /// The pinned sha256.
        expected: &'static str,
        /// How to install the right one.
        install: String,
    },
    /// A file of the encoder's folder that cannot be read.
    #[error("{}: {message}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The reader's message.
        message: String,
    },
    /// A weights file that lacks a tensor, or has one of the wrong shape.
    #[error("{}: {message}", path.display())]
    Weights {
        /// The weights file.
        path: PathBuf,
        /// Which tensor, and what is wrong with it.
        message: String,
    },
    /// An instruction with nothing to embed.
    #[error("an empty instruction: say what the robot should do")]
    Empty,
    /// An encoder name that is not known.
    #[error("unknown text encoder `{0}` (known: minilm, wordllama, table)")]
    Unknown(String),
    /// The tokenizer failed on an instruction.
    #[error("instruction {text:?}: {message}")]
    Tokenize {
        /// The instruction.
        text: String,
        /// The tokenizer's message.
        message: String,
    },
    /// A tensor operation failed (a bug, or weights of the wrong model).
    #[error("tensor operation failed: {0}")]
    Tensor(candle_core::Error),
}

/// A candle error, said once: its message is in this one's (not also its source, which `{:#}`
/// would print a second time).
impl From<candle_core::Error> for Error {
    fn from(error: candle_core::Error) -> Self {
        Error::Tensor(error)
    }
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
