//! dpdata ingest: reads robot logs (MCAP with ROS 2 CDR, ROS 1 or JSON messages; ROS 1 and ROS 2 bags
//! through rosbags), LeRobot datasets and diffusion_policy zarr buffers, maps their topics or arrays to
//! features as `dpdata.toml` says, and writes a dpdata dataset with training chunks. The layers and
//! where each kind of change goes: `ARCHITECTURE.md` at the repository root.

#[cfg(feature = "rosbags")]
pub mod bags;
pub mod check;
mod error;
pub mod hostile;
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
