//! LeRobot dataset folders as an ingest source: their features are the arrays a mapping selects from.

use std::path::Path;

use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::{Column, Config, Episode, FeatureShape};
use rayon::prelude::*;

use super::{ArraySource, BuildEpisode, EpisodeRead, RawEpisode, EPISODE_BATCH};
use crate::mapping::{SourceArray, SourceColumn};
use crate::{Error, Result};

/// An opened LeRobot dataset.
pub struct LeRobotSource {
    /// The dataset.
    pub dataset: LeRobotDataset,
}

impl LeRobotSource {
    /// Opens a LeRobot dataset; its video frames are taken within `config.video_tolerance_s`.
    pub fn open(path: &Path, config: &Config) -> Result<LeRobotSource> {
        let mut dataset = LeRobotDataset::open(path)?;
        if let Some(tolerance) = config.video_tolerance_s {
            if !(tolerance.is_finite() && tolerance >= 0.0) {
                return Err(dpdata_schemas::Error::config(
                    "video_tolerance_s",
                    format!("{tolerance} is not a time in seconds (0 or more)"),
                )
                .into());
            }
            dataset.video_tolerance_s = tolerance;
        }
        Ok(LeRobotSource { dataset })
    }

    /// The columns of an episode read from `dataset`, by feature name.
    fn columns(dataset: &LeRobotDataset, episode: Episode) -> Vec<(String, SourceColumn)> {
        dataset
            .spec
            .features
            .iter()
            .zip(episode.columns)
            .map(|(f, column)| {
                let column = match column {
                    Column::Vector(v) => SourceColumn::Values(v),
                    Column::Image(frames) => SourceColumn::Encoded(frames),
                };
                (f.name.clone(), column)
            })
            .collect()
    }
}

impl ArraySource for LeRobotSource {
    fn arrays(&self) -> Vec<SourceArray> {
        self.dataset
            .spec
            .features
            .iter()
            .map(|f| SourceArray {
                name: f.name.clone(),
                row_shape: match f.shape {
                    FeatureShape::Vector { dim } => vec![dim],
                    FeatureShape::Image {
                        height,
                        width,
                        channels,
                    } => vec![height as usize, width as usize, channels as usize],
                },
            })
            .collect()
    }

    fn fps(&self) -> Option<u32> {
        Some(self.dataset.info.fps)
    }

    fn robot_type(&self) -> Option<String> {
        self.dataset.info.robot_type.clone()
    }

    fn warnings(&self) -> Vec<String> {
        self.dataset.skipped.clone()
    }

    /// Every column is read (a data file at a time); empty episodes are left out without a word, as
    /// LeRobot writes none.
    fn episode_count(&self) -> usize {
        self.dataset.episodes.len()
    }

    fn episode_lengths(&self) -> Vec<usize> {
        self.dataset
            .episodes
            .iter()
            .map(|e| self.dataset.read_length(e))
            .collect()
    }

    fn select(&mut self, selection: &super::EpisodeSelection) -> Result<()> {
        self.dataset
            .episodes
            .retain(|e| !selection.leave_out.contains(&e.index));
        self.dataset.prefixes = selection.prefixes.clone();
        Ok(())
    }

    fn episodes(
        &self,
        read: &EpisodeRead<'_>,
        build: &BuildEpisode<'_>,
        sink: &mut dyn FnMut(Vec<Episode>) -> Result<()>,
    ) -> Result<Vec<String>> {
        // Only the features the mapping uses are read: a camera it leaves out is not decoded.
        let dataset = self.dataset.with_features(read.needed);
        let mut left_out = Vec::new();
        let mut pending: Vec<Episode> = Vec::new();
        let mut flush = |pending: &mut Vec<Episode>, left_out: &mut Vec<String>| -> Result<()> {
            let built: Vec<Result<Episode>> = std::mem::take(pending)
                .into_par_iter()
                .map(|episode| {
                    let (length, task, origin) =
                        (episode.length, episode.task.clone(), episode.origin.clone());
                    build(RawEpisode {
                        columns: Self::columns(&dataset, episode),
                        length,
                        task: Some(task),
                        origin,
                    })
                })
                .collect();
            let mut episodes = Vec::with_capacity(built.len());
            for episode in built {
                match episode {
                    Ok(episode) => episodes.push(episode),
                    Err(e) if read.keep_going => {
                        left_out.push(format!("skipped (--keep-going): {e}"))
                    }
                    Err(e) => return Err(e),
                }
            }
            sink(episodes)
        };
        let range = read.range.clone().unwrap_or(0..dataset.episodes.len());
        // Episodes are read in runs; a run stops at an episode that cannot be read, which
        // --keep-going leaves out before the next run starts after it.
        let mut next = range.start;
        while next < range.end {
            let mut reached = next;
            let mut written = true;
            let outcome =
                dataset.read_episode_range(next..range.end, read.index, |episode| -> Result<()> {
                    reached += 1;
                    if episode.length > 0 {
                        pending.push(episode);
                    }
                    if pending.len() == EPISODE_BATCH {
                        flush(&mut pending, &mut left_out).inspect_err(|_| written = false)?;
                    }
                    Ok(())
                });
            match outcome {
                Ok(()) => break,
                Err(e) if !written => return Err(e),
                Err(e) => {
                    let episode = dataset.episodes[reached].index;
                    if !read.keep_going {
                        return Err(Error::input(
                            &dataset.root,
                            format!(
                                "episode {episode}: {e} (--keep-going leaves out the episodes \
                                 that cannot be read and keeps the rest; `dpdata check` lists \
                                 every problem of the dataset)"
                            ),
                        ));
                    }
                    left_out.push(format!("episode {episode} skipped (--keep-going): {e}"));
                    next = reached + 1;
                }
            }
        }
        flush(&mut pending, &mut left_out)?;
        Ok(left_out)
    }
}
