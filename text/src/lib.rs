//! Frozen instruction encoders for language-conditioned policies: all-MiniLM-L6-v2 (a BERT forward
//! pass) and wordllama (static token rows), their weights from pinned PyPI wheels, checked by sha256.
//! A foundation crate: it depends on no dpdata crate, and ingest, augment and train may all use it.

mod encoder;
mod error;
mod minilm;
mod wordllama;

pub use encoder::{cosine, Embedding, EncoderInfo, EncoderKind, TextEncoder, FOLDER_VARIABLE};
pub use error::{Error, Result};
