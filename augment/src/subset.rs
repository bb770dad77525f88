//! `dpdata select`: some of a dataset's episodes written as a new dataset by the same writer (chunks
//! and stats recomputed over the subset), each keeping its origin and lineage (a parent that is not
//! selected is dropped from it, the old index kept in its params), and its mode when the source has
//! `dpdata/modes.parquet`.

use std::path::Path;

use dpdata_modes::episodes::{EpisodeMode, EpisodeModes};
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::{Lineage, Manifest};
use dpdata_schemas::{DatasetWriter, Provenance, WrittenDataset};
use serde_json::json;

use crate::Result;

/// Writes the episodes `chosen` (indices of `dataset`, ascending) of `dataset` to `out`; `why` (the
/// filter) goes into the report.
pub fn write_subset(
    dataset: &Path,
    chosen: &[usize],
    out: &Path,
    overwrite: bool,
    why: &str,
) -> Result<WrittenDataset> {
    let manifest = Manifest::of_dataset(dataset)?;
    if chosen.is_empty() {
        return Err(dpdata_schemas::Error::invalid(
            dataset.display().to_string(),
            format!("no episode matches {why}: nothing to write"),
        )
        .into());
    }
    let source = LeRobotDataset::open(dataset)?;
    let mut writer = DatasetWriter::create(
        out,
        source.spec.clone(),
        Some(&manifest.config.chunks),
        overwrite,
    )?
    // Cameras stay stored as the source stores them (PNG, or video re-encoded).
    .with_output(&manifest.config.output)?;
    let position = |old: usize| chosen.iter().position(|c| *c == old);
    let mut lineages = Vec::with_capacity(chosen.len());
    let mut subset = source.clone();
    subset.episodes.retain(|e| position(e.index).is_some());
    subset.read_episodes(0, |mut episode| {
        let old = episode.origin.source_episode;
        let entry = manifest.episodes.iter().find(|e| e.episode_index == old);
        if let Some(entry) = entry {
            episode.origin = entry.origin.clone();
        }
        let mut lineage = entry.map_or_else(Lineage::original, |e| e.lineage.clone());
        if let Some(parent) = lineage.parent {
            lineage.parent = position(parent);
            if lineage.parent.is_none() {
                let params = lineage.params.get_or_insert_with(|| json!({}));
                if let Some(object) = params.as_object_mut() {
                    object.insert("source_parent".into(), parent.into());
                }
            }
        }
        lineages.push(lineage);
        writer.write_episodes(vec![episode])
    })?;
    let provenance = Provenance {
        config: manifest.config.clone(),
        inputs: manifest.inputs.clone(),
        seeds: manifest.seeds.clone(),
        report: json!({ "select": {
            "source": dataset.display().to_string(),
            "where": why,
            "episodes": chosen,
        }}),
        lineages,
        augment: manifest.augment.clone(),
        shard: None,
    };
    let written = writer.finish(Some(provenance))?;
    if let Some(modes) = EpisodeModes::read(dataset)? {
        let episodes = chosen
            .iter()
            .enumerate()
            .filter_map(|(new, old)| {
                modes
                    .episodes
                    .iter()
                    .find(|e| e.episode == *old)
                    .map(|e| EpisodeMode { episode: new, ..*e })
            })
            .collect();
        EpisodeModes {
            model: modes.model,
            episodes,
        }
        .write(&written.path)?;
    }
    Ok(written)
}
