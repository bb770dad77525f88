//! Log inputs (MCAP): topics mapped to features, multi-rate streams synchronized onto a fixed frame
//! grid, and cut into episodes.

pub mod collect;
pub mod episodes;
pub mod plan;
pub mod sync;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::{Error, Result};
pub use collect::{collect, Collected, TopicCounts};
pub use episodes::{build, feature_specs, LogEpisode, SyncReport};
pub use plan::LogPlan;

/// What ingest saw of one log file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogReport {
    /// How the file was read: `chunk indexes`, or `linear (why not through the indexes)`.
    pub reader: String,
    /// Per topic: messages read, decoded, skipped and why.
    pub topics: BTreeMap<String, TopicCounts>,
    /// Synchronization: windows, ticks, stale ticks, staleness per source.
    pub sync: SyncReport,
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
