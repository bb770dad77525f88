//! Layer 1 of dpdata: the dataset format, over `dpdata-core` and `dpdata-media`.
//! Holds the config (`dpdata.toml`), the LeRobot v2/v3 reader and v3 writer, training chunks with
//! their action representations, stats and normalizers, the manifest and crash-safe output folders.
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
mod error;
pub mod feature_config;
pub mod frames;
pub mod image_stats;
pub mod lerobot;
pub mod limits;
pub mod log_config;
pub mod manifest;
pub mod parquet_footer;
pub mod path_spec;
pub mod selection;
pub mod stats;

pub use config::Config;
pub use dataset::{DatasetWriter, Provenance, WrittenDataset};
pub use episode::{Column, DatasetSpec, Episode, EpisodeOrigin, FeatureShape, FeatureSpec};
pub use error::{Error, Result};
