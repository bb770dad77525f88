//! LeRobot dataset folders as an ingest source: their features are the arrays a mapping selects from.

use std::path::Path;

use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::{Column, Episode, FeatureShape};

use crate::mapping::{SourceArray, SourceColumn};
use crate::Result;

/// Opens a LeRobot dataset.
pub fn open(path: &Path) -> Result<LeRobotDataset> {
    Ok(LeRobotDataset::open(path)?)
}

/// The dataset's features as mapping sources.
pub fn source_arrays(dataset: &LeRobotDataset) -> Vec<SourceArray> {
    dataset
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

/// The columns of an episode read from the dataset, by feature name.
pub fn source_columns(dataset: &LeRobotDataset, episode: Episode) -> Vec<(String, SourceColumn)> {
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
