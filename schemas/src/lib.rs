//! The dpdata dataset format and everything shared by the pipeline's crates: the config
//! (`dpdata.toml`), the LeRobot v2/v3 reader and v3 writer, training chunks with their action
//! representations, stats and normalizers, the manifest, crash-safe output folders and the sample task.
//!
//! How the crates depend on each other and where each kind of change goes: `ARCHITECTURE.md` at
//! the repository root.

pub mod arrow_util;
pub mod atomic;
pub mod chunk;
pub mod config;
pub mod confine;
pub mod dataset;
pub mod episode;
pub mod episode_modes;
mod error;
pub mod feature_config;
pub mod images;
pub mod key_value;
pub mod lerobot;
pub mod limits;
pub mod log_config;
pub mod manifest;
pub mod modes;
pub mod parquet_footer;
pub mod path_spec;
pub mod planar;
pub mod pusht;
#[cfg(feature = "python")]
pub mod python;
pub mod random_erasing;
pub mod rng;
pub mod sample_task;
pub mod selection;
pub mod stats;
pub mod video;

pub use config::Config;
pub use dataset::{DatasetWriter, Provenance, WrittenDataset};
pub use episode::{Column, DatasetSpec, Episode, EpisodeOrigin, FeatureShape, FeatureSpec};
pub use error::{Error, Result};
