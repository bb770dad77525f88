//! Layer 3 of dpdata: frozen instruction encoders, depending on no dpdata crate; the binary hands
//! their vectors to train. Holds all-MiniLM-L6-v2 (a BERT forward pass) and wordllama (static token
//! rows), their weights from pinned PyPI wheels, checked by sha256.

mod encoder;
mod error;
mod minilm;
mod wordllama;

pub use encoder::{cosine, Embedding, EncoderInfo, EncoderKind, TextEncoder, FOLDER_VARIABLE};
pub use error::{Error, Result};
