//! LeRobot dataset folders as an ingest source: their features are the arrays a mapping selects from.

use std::path::Path;

use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::{Column, Episode, FeatureShape};
use rayon::prelude::*;

use super::{ArraySource, BuildEpisode, RawEpisode, EPISODE_BATCH};
use crate::mapping::{SourceArray, SourceColumn};
use crate::Result;

/// An opened LeRobot dataset.
pub struct LeRobotSource {
    /// The dataset.
    pub dataset: LeRobotDataset,
}

impl LeRobotSource {
    /// Opens a LeRobot dataset.
    pub fn open(path: &Path) -> Result<LeRobotSource> {
        Ok(LeRobotSource {
            dataset: LeRobotDataset::open(path)?,
        })
    }

    /// The columns of an episode read from the dataset, by feature name.
    fn columns(&self, episode: Episode) -> Vec<(String, SourceColumn)> {
        self.dataset
            .spec
            .features
            .iter()
            .zip(episode.columns)
            .map(|(f, column)| {
                let column = match column {
                    Column::Vector(v) => SourceColumn::Values(v),
                    Column::Image(pngs) => SourceColumn::Png(pngs),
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

    fn episodes(
        &self,
        index: usize,
        _needed: &[String],
        range: Option<std::ops::Range<usize>>,
        build: &BuildEpisode<'_>,
        sink: &mut dyn FnMut(Vec<Episode>) -> Result<()>,
    ) -> Result<Vec<String>> {
        let mut pending: Vec<Episode> = Vec::new();
        let mut flush = |pending: &mut Vec<Episode>| -> Result<()> {
            let built = std::mem::take(pending)
                .into_par_iter()
                .map(|episode| {
                    let (length, task, origin) =
                        (episode.length, episode.task.clone(), episode.origin.clone());
                    build(RawEpisode {
                        columns: self.columns(episode),
                        length,
                        task: Some(task),
                        origin,
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            sink(built)
        };
        let range = range.unwrap_or(0..self.dataset.episodes.len());
        self.dataset
            .read_episode_range(range, index, |episode: Episode| -> Result<()> {
                if episode.length > 0 {
                    pending.push(episode);
                }
                if pending.len() == EPISODE_BATCH {
                    flush(&mut pending)?;
                }
                Ok(())
            })?;
        flush(&mut pending)?;
        Ok(Vec::new())
    }
}
