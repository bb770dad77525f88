//! The dataset being shown: its LeRobot part plus dpdata's chunk spec and manifest when present.

use std::path::{Path, PathBuf};

use dpdata_schemas::chunk::table::ChunksFile;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::Manifest;
use dpdata_schemas::Episode;

use crate::Result;

/// An opened dataset (dpdata or plain LeRobot v2/v3).
#[derive(Debug, Clone)]
pub struct VizDataset {
    /// The folder as given.
    pub root: PathBuf,
    /// The LeRobot reader.
    pub lerobot: LeRobotDataset,
    /// `dpdata/chunks.json`, for a dpdata dataset.
    pub chunks: Option<ChunksFile>,
    /// `dpdata/manifest.json`, for a dpdata dataset.
    pub manifest: Option<Manifest>,
}

impl VizDataset {
    /// Opens the dataset at `root`.
    pub fn open(root: &Path) -> Result<VizDataset> {
        let lerobot = LeRobotDataset::open(root)?;
        let dpdata = root.join("dpdata");
        let chunks = match dpdata.join("chunks.json") {
            p if p.is_file() => Some(ChunksFile::read(&p)?),
            _ => None,
        };
        let manifest = match dpdata.join("manifest.json") {
            p if p.is_file() => Some(Manifest::read(&p)?),
            _ => None,
        };
        Ok(VizDataset {
            root: root.to_path_buf(),
            lerobot,
            chunks,
            manifest,
        })
    }

    /// The dataset's name in messages and recordings (its folder).
    pub fn name(&self) -> String {
        self.root.display().to_string()
    }

    /// Every episode index, in order.
    pub fn episode_indices(&self) -> Vec<usize> {
        self.lerobot.episodes.iter().map(|e| e.index).collect()
    }

    /// Frames over the episodes in `episodes`.
    pub fn frames_of(&self, episodes: &[usize]) -> usize {
        self.lerobot
            .episodes
            .iter()
            .filter(|e| episodes.contains(&e.index))
            .map(|e| e.length)
            .sum()
    }

    /// Reads the episodes in `episodes` in index order, handing each with its index to `sink`.
    pub fn read(
        &self,
        episodes: &[usize],
        mut sink: impl FnMut(usize, Episode) -> Result<()>,
    ) -> Result<()> {
        let mut subset = self.lerobot.clone();
        subset.episodes.retain(|e| episodes.contains(&e.index));
        subset.read_episodes(0, |episode: Episode| {
            let index = episode.origin.source_episode;
            sink(index, episode)
        })
    }
}
