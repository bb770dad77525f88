//! Log inputs (MCAP): topics mapped to features, multi-rate streams synchronized onto a fixed frame
//! grid, and cut into episodes.

pub mod collect;
pub mod episodes;
pub mod frames;
pub mod plan;
pub mod source;
pub mod sync;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use crate::error::FeatureError;
use crate::source::mcap::{McapChannel, RawMessage};
use crate::{Error, Result};
pub use collect::{collect, Collected, TopicCounts};
pub use episodes::{build, feature_specs, LogEpisode, SyncReport};
pub use plan::LogPlan;

/// What ingest saw of one log file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogReport {
    /// How the file was read: `chunk indexes`, or `linear (why not through the indexes)`.
    pub reader: String,
    /// Per topic: messages read, decoded, skipped and why.
    pub topics: BTreeMap<String, TopicCounts>,
    /// Synchronization: windows, ticks, stale ticks, staleness per source.
    pub sync: SyncReport,
}

/// What cutting one log into episodes saw, besides the episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct LogOutcome {
    /// Things skipped or worth knowing.
    pub warnings: Vec<String>,
    /// Whether the log ended early: what was complete was read.
    pub truncated: bool,
    /// Per topic counts and synchronization.
    pub log: LogReport,
}

/// The MCAP files in a folder, in name order (a split bag or a folder of episodes); `None` if it holds
/// none.
pub fn files_in(folder: &Path) -> Result<Option<Vec<PathBuf>>> {
    let entries = std::fs::read_dir(folder).map_err(|e| Error::input(folder, e.to_string()))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap") && p.is_file())
        .collect();
    files.sort();
    Ok((!files.is_empty()).then_some(files))
}

/// How a log input's messages were read.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MessagesRead {
    /// Channels (for a multi-file read, those of the last file).
    pub channels: BTreeMap<u16, McapChannel>,
    /// `linear`, `rosbags`, or `storage files (...)`.
    pub reader: String,
    /// Count mismatches and the like.
    pub warnings: Vec<String>,
    /// Why an MCAP file ended early.
    pub truncated: Option<String>,
}

/// Passes every message of a log input (MCAP in file order, a ROS bag in time order) to `on_message`.
pub fn read_messages(
    path: &Path,
    kind: crate::SourceKind,
    on_message: &mut (impl FnMut(&McapChannel, RawMessage<'_>) + Send),
) -> Result<MessagesRead> {
    if kind == crate::SourceKind::Mcap {
        let scan = crate::source::mcap::read(path, |c, m| {
            on_message(c, m);
            Ok(())
        })?;
        return Ok(MessagesRead {
            channels: scan.channels,
            reader: "linear".into(),
            warnings: Vec::new(),
            truncated: scan.truncated,
        });
    }
    read_bag_messages(path, on_message)
}

#[cfg(feature = "rosbags")]
fn read_bag_messages(
    path: &Path,
    on_message: &mut (impl FnMut(&McapChannel, RawMessage<'_>) + Send),
) -> Result<MessagesRead> {
    let read = crate::bags::read_with_fallback(path, on_message, &mut || {})?;
    Ok(MessagesRead {
        channels: read.channels,
        reader: read.reader,
        warnings: read.warnings,
        truncated: None,
    })
}

#[cfg(not(feature = "rosbags"))]
fn read_bag_messages(
    path: &Path,
    _: &mut (impl FnMut(&McapChannel, RawMessage<'_>) + Send),
) -> Result<MessagesRead> {
    Err(Error::input(
        path,
        "this dpdata was built without the `rosbags` feature, so ROS bags cannot be read (MCAP can)",
    ))
}
