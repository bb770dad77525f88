//! dpdata ingest: reads LeRobot datasets and diffusion_policy zarr buffers, maps their arrays to
//! features as `dpdata.toml` says, and writes a dpdata dataset with training chunks.

#[cfg(feature = "rosbags")]
pub mod bags;
mod error;
pub mod hostile;
pub mod kind;
pub mod logs;
pub mod mapping;
pub mod message;
pub mod pipeline;
pub mod sample_logs;
pub mod source;

pub use error::{Error, Result};
pub use kind::SourceKind;
pub use pipeline::{ingest, IngestReport, IngestRequest, InputReport, SkippedInput};
