//! Layer 3 of dpdata: inputs to datasets, over layers 0-2.
//! Holds the sources (MCAP, ROS bags through rosbags, LeRobot, diffusion_policy zarr), message
//! decoding, sync into episodes, the feature mapping, `check`/`repair`, and `inspect`'s reports.
//!
//! Robot logs (MCAP with ROS 2 CDR, ROS 1 or JSON messages; ROS 1 and ROS 2 bags), LeRobot datasets
//! and zarr buffers are mapped to features as `dpdata.toml` says and written as a dpdata dataset with
//! training chunks. The layers and where each kind of change goes: `ARCHITECTURE.md` at the
//! repository root.

#[cfg(feature = "rosbags")]
pub mod bags;
pub mod check;
mod error;
pub mod hostile;
pub mod inspect;
pub mod kind;
pub mod logs;
pub mod mapping;
pub mod merge;
pub mod message;
pub mod pipeline;
pub mod repair;
mod report;
pub mod sample_logs;
pub mod shard;
pub mod source;

pub use error::{Error, Result};
pub use kind::SourceKind;
pub use pipeline::{check_input, ingest, EpisodeWindows, IngestRequest, InputCheck};
pub use report::{IngestReport, InputReport, SkippedInput};
pub use source::EpisodeSelection;
