//! LeRobot dataset folders as an ingest source: their features are the arrays a mapping selects from.

use std::path::Path;

use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::{Column, Config, Episode, FeatureShape};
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
        needed: &[String],
        range: Option<std::ops::Range<usize>>,
        build: &BuildEpisode<'_>,
        sink: &mut dyn FnMut(Vec<Episode>) -> Result<()>,
    ) -> Result<Vec<String>> {
        // Only the features the mapping uses are read: a camera it leaves out is not decoded.
        let dataset = self.dataset.with_features(needed);
        let mut pending: Vec<Episode> = Vec::new();
        let mut flush = |pending: &mut Vec<Episode>| -> Result<()> {
            let built = std::mem::take(pending)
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
                .collect::<Result<Vec<_>>>()?;
            sink(built)
        };
        let range = range.unwrap_or(0..dataset.episodes.len());
        dataset.read_episode_range(range, index, |episode: Episode| -> Result<()> {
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
