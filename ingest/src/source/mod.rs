//! Ingest sources, one module per kind: LeRobot datasets, diffusion_policy zarr buffers and MCAP files
//! (ROS bags are in `bags`). The array sources (LeRobot, zarr) sit behind [`ArraySource`], so the
//! pipeline orchestrates them without knowing their kind; logs map topics instead and go through
//! `logs`.

use std::path::Path;

use dpdata_schemas::config::Config;
use dpdata_schemas::{Episode, EpisodeOrigin};

use crate::kind::SourceKind;
use crate::mapping::{SourceArray, SourceColumn};
use crate::Result;

pub mod lerobot;
pub mod mcap;
mod mcap_chunk;
mod mcap_lengths;
pub mod zarr;

/// Episodes built in parallel and handed to the writer together.
pub(crate) const EPISODE_BATCH: usize = 16;

/// One episode as a source reads it: its columns by array name, before the mapping builds features.
pub struct RawEpisode {
    /// Columns by array name.
    pub columns: Vec<(String, SourceColumn)>,
    /// Frames.
    pub length: usize,
    /// Its task, when the source names one.
    pub task: Option<String>,
    /// Where it came from.
    pub origin: EpisodeOrigin,
}

/// Builds a dataset episode from a raw one (the mapping, then the checks against the spec).
pub type BuildEpisode<'a> = dyn Fn(RawEpisode) -> Result<Episode> + Sync + 'a;

/// Which source episodes of a dataset input are read, and how far: all of them whole by default.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EpisodeSelection {
    /// Source episodes left out, by index.
    pub leave_out: std::collections::BTreeSet<usize>,
    /// Source episodes read only up to a frame, index to the frames kept (their verified prefix).
    pub prefixes: std::collections::BTreeMap<usize, usize>,
}

impl EpisodeSelection {
    /// Every episode, whole.
    pub fn is_all(&self) -> bool {
        self.leave_out.is_empty() && self.prefixes.is_empty()
    }
}

/// An input read as named arrays: what it holds, and its episodes in order.
pub trait ArraySource: Send + Sync {
    /// The arrays a mapping selects from.
    fn arrays(&self) -> Vec<SourceArray>;
    /// The frame rate it was recorded at, when it says.
    fn fps(&self) -> Option<u32>;
    /// The robot type it names.
    fn robot_type(&self) -> Option<String>;
    /// What opening it left out, and why.
    fn warnings(&self) -> Vec<String>;
    /// Episodes it holds, empty ones included.
    fn episode_count(&self) -> usize;
    /// Each episode's frames, as its metadata says (before anything is read).
    fn episode_lengths(&self) -> Vec<usize>;
    /// Reads only the episodes `selection` keeps, as if the input held no others, each up to its
    /// prefix where it has one (`dpdata check --repair` drops or cuts the damaged ones); an error
    /// for a source that cannot.
    fn select(&mut self, selection: &EpisodeSelection) -> Result<()>;
    /// Every episode `read` asks for, built by `build` in parallel batches and handed to `sink` in
    /// order; returns what was left out (empty episodes over the whole input, so every shard of it
    /// says the same, and with `keep_going` each episode that could not be read or built, named
    /// with its error). Without `keep_going` such an episode fails the input, its error naming it.
    fn episodes(
        &self,
        read: &EpisodeRead<'_>,
        build: &BuildEpisode<'_>,
        sink: &mut dyn FnMut(Vec<Episode>) -> Result<()>,
    ) -> Result<Vec<String>>;
}

/// What one [`ArraySource::episodes`] call reads.
#[derive(Debug, Clone)]
pub struct EpisodeRead<'a> {
    /// The input's place in the ingest (it goes into each episode's origin).
    pub index: usize,
    /// The arrays the mapping needs; the others are not read.
    pub needed: &'a [String],
    /// The source episodes to read (indices; all when `None`).
    pub range: Option<std::ops::Range<usize>>,
    /// Leave out, named, an episode that cannot be read or built, instead of failing the input.
    pub keep_going: bool,
}

/// Opens an array source of `kind` (LeRobot or zarr); `None` for log kinds.
pub fn open_arrays(
    path: &Path,
    kind: SourceKind,
    config: &Config,
) -> Result<Option<Box<dyn ArraySource>>> {
    Ok(match kind {
        SourceKind::Lerobot => Some(Box::new(lerobot::LeRobotSource::open(path, config)?)),
        SourceKind::Zarr => Some(Box::new(zarr::ZarrSource::open_mapped(path, config)?)),
        SourceKind::Mcap | SourceKind::Bag | SourceKind::Rosbag2 => None,
    })
}
