//! The LeRobot dataset format: `info.json`, the `huggingface` metadata, the v3.0 writer and the
//! v2.0/v2.1/v3.0 reader.

pub mod hf;
pub mod info;
pub mod read;
pub mod video_files;
pub mod write;

pub use info::{CodebaseVersion, FeatureInfo, Info};
pub use read::{EpisodeEntry, LeRobotDataset};
pub use write::{EpisodeMeta, FeatureStats, LeRobotWriter, PreparedEpisode, SpilledColumns};
