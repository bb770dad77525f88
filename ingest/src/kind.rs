//! Input kinds and their detection from what a path holds.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The eight bytes an MCAP file starts (and ends) with.
pub const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A kind of input ingest can read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// A LeRobot dataset folder (v2.0, v2.1, v3.0).
    Lerobot,
    /// A diffusion_policy ReplayBuffer zarr folder.
    Zarr,
    /// An MCAP file.
    Mcap,
    /// A ROS 1 `.bag` file (read through rosbags).
    Bag,
    /// A ROS 2 bag: a folder with `metadata.yaml`, or a `.db3` file (read through rosbags).
    Rosbag2,
}

impl SourceKind {
    /// Whether it is a log (one recording, cut into episodes by time), not a dataset of episodes.
    pub fn is_log(self) -> bool {
        matches!(
            self,
            SourceKind::Mcap | SourceKind::Bag | SourceKind::Rosbag2
        )
    }

    /// The kind's name as the CLI and manifest spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            SourceKind::Lerobot => "lerobot",
            SourceKind::Zarr => "zarr",
            SourceKind::Mcap => "mcap",
            SourceKind::Bag => "bag",
            SourceKind::Rosbag2 => "rosbag2",
        }
    }

    /// Detects the kind of `path`: a file with the MCAP magic is MCAP, a folder with `meta/info.json` is
    /// LeRobot, a `.zgroup`/`zarr.json` group with `meta/episode_ends` is zarr.
    pub fn detect(path: &Path) -> Result<SourceKind> {
        if !path.exists() {
            return Err(Error::input(path, "does not exist"));
        }
        if path.is_file() {
            let mut head = [0u8; 16];
            let read = std::fs::File::open(path)
                .and_then(|mut f| std::io::Read::read(&mut f, &mut head))
                .unwrap_or(0);
            if head[..read].starts_with(MCAP_MAGIC) {
                return Ok(SourceKind::Mcap);
            }
            if head[..read].starts_with(b"#ROSBAG V2.0") {
                return Ok(SourceKind::Bag);
            }
            if head[..read].starts_with(b"SQLite format 3\0") {
                return Ok(SourceKind::Rosbag2);
            }
            return Err(Error::input(
                path,
                "unknown file kind: neither MCAP (magic bytes), a ROS 1 bag (`#ROSBAG V2.0`) nor a ROS 2 .db3; inputs are MCAP files, ROS bags, LeRobot dataset folders or zarr folders",
            ));
        }
        if path.join("meta/info.json").is_file() {
            return Ok(SourceKind::Lerobot);
        }
        if path.join("metadata.yaml").is_file() {
            return Ok(SourceKind::Rosbag2);
        }
        let zarr_group = path.join(".zgroup").is_file() || path.join("zarr.json").is_file();
        if zarr_group || path.join("meta/episode_ends").is_dir() {
            return Ok(SourceKind::Zarr);
        }
        if path.join("meta").is_dir() || path.join("data").is_dir() {
            return Err(Error::input(
                path,
                "looks like a LeRobot dataset but meta/info.json is missing; a zarr ReplayBuffer needs .zgroup and meta/episode_ends",
            ));
        }
        Err(Error::input(
            path,
            "unknown input kind: expected a LeRobot dataset folder (meta/info.json) or a zarr ReplayBuffer (.zgroup, data/, meta/episode_ends); force one with --kind",
        ))
    }
}

/// Whether `path` starts with the MCAP magic.
pub fn is_mcap(path: &Path) -> bool {
    let mut head = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
        .is_ok()
        && head == MCAP_MAGIC
}
