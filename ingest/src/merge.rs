//! `dpdata merge`: ingested dpdata datasets with the same features, fps, chunk spec and config become
//! one, as LeRobot's aggregate does (tasks by string in first-seen order, episode and frame indices
//! offset, files rolled, a row group per episode or per 16 MB of its camera frames), with every
//! episode's origin and every input's record and report kept.
//!
//! The shards of one sharded ingest (`dpdata ingest --shard I/N`) merge into the dataset the whole
//! ingest writes, byte for byte: their inputs are put back in the ingest's order (each shard's manifest
//! records every input's place), a dataset input split across shards becomes one input again, and the
//! episodes are written in the ingest's order through the same writer. The stats (per feature, and the
//! chunk table's normalizers) are merged from each episode's mergeable stats in episode order, as the
//! ingest merges them: the parts' dataset-level stats are not reused, since merging float moments in
//! another grouping gives other last bits.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dpdata_schemas::chunk::table::ChunksFile;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::{InputRecord, Manifest};
use dpdata_schemas::{DatasetWriter, Episode, Provenance};
use rayon::prelude::*;
use serde_json::Value;

use crate::report::{IngestReport, InputReport, InputReportsWriter, SkippedInput};
use crate::{Error, Result};

/// Episodes handed to the writer at a time (their stats are computed in parallel).
const WRITE_BATCH: usize = 16;

/// What to merge, and where.
#[derive(Debug, Clone)]
pub struct MergeRequest {
    /// The datasets, in order (shards may come in any order).
    pub parts: Vec<PathBuf>,
    /// The dataset folder to create.
    pub out: PathBuf,
    /// Replace an existing dataset at `out`.
    pub overwrite: bool,
}

/// One dataset to merge, opened: its manifest, report, episode list and chunk table read.
pub struct Part {
    path: PathBuf,
    manifest: Manifest,
    /// The LeRobot part and the chunk table (`None` for a shard that holds no input).
    data: Option<(LeRobotDataset, ChunksFile)>,
    inputs: Vec<InputReport>,
    skipped: Vec<SkippedInput>,
}

impl Part {
    /// Opens the dataset at `path` for a merge.
    pub fn open(path: &Path) -> Result<Part> {
        let manifest = Manifest::of_dataset(path)?;
        let empty_shard = manifest.shard.is_some() && manifest.inputs.is_empty();
        let data = match empty_shard {
            true => None,
            false => Some((
                LeRobotDataset::open(path)?,
                ChunksFile::read(&path.join("dpdata/chunks.json"))?,
            )),
        };
        let report_path = path.join("dpdata/report.json");
        let text = std::fs::read(&report_path)
            .map_err(|e| Error::input(&report_path, format!("cannot read it: {e}")))?;
        let report: Value = serde_json::from_slice(&text)
            .map_err(|e| Error::input(&report_path, format!("not JSON: {e}")))?;
        let (Some(inputs), None) = (report.get("inputs"), &manifest.augment) else {
            return Err(Error::input(
                path,
                "is not an ingested dataset (augmented or selected): merge the ingested datasets, then augment the merge",
            ));
        };
        let parse = |value: &Value, what: &str| {
            Error::input(
                &report_path,
                format!("`{what}` is not an ingest's: {value}"),
            )
        };
        let inputs: Vec<InputReport> =
            serde_json::from_value(inputs.clone()).map_err(|_| parse(inputs, "inputs"))?;
        let skipped: Vec<SkippedInput> = match report.get("skipped") {
            Some(skipped) => {
                serde_json::from_value(skipped.clone()).map_err(|_| parse(skipped, "skipped"))?
            }
            None => Vec::new(),
        };
        if inputs.len() != manifest.inputs.len() {
            return Err(Error::input(
                path,
                format!(
                    "its report lists {} inputs and its manifest {}",
                    inputs.len(),
                    manifest.inputs.len()
                ),
            ));
        }
        Ok(Part {
            path: path.to_path_buf(),
            manifest,
            data,
            inputs,
            skipped,
        })
    }

    /// The LeRobot part, which a part with episodes has.
    fn dataset(&self) -> Result<&LeRobotDataset> {
        self.data
            .as_ref()
            .map(|(dataset, _)| dataset)
            .ok_or_else(|| Error::input(&self.path, "holds no episodes"))
    }

    /// Why `self` cannot be merged with `first` (a part with episodes), naming both.
    fn mismatch(&self, first: &Part) -> Option<Error> {
        let difference = self
            .data_mismatch(first)
            .or_else(|| self.provenance_mismatch(first));
        difference.map(|d| {
            Error::input(
                &self.path,
                format!("cannot merge with {}: {d}", first.path.display()),
            )
        })
    }

    /// A difference of fps, features or chunk spec (none if either holds no episodes).
    fn data_mismatch(&self, first: &Part) -> Option<String> {
        let ((a, first_chunks), (b, chunks)) = (first.data.as_ref()?, self.data.as_ref()?);
        let (a, b) = (&a.spec, &b.spec);
        if a.fps != b.fps {
            Some(format!("fps {} vs {}", a.fps, b.fps))
        } else if a.features != b.features {
            let names = |s: &dpdata_schemas::DatasetSpec| {
                s.features
                    .iter()
                    .map(|f| f.name.clone())
                    .collect::<Vec<_>>()
            };
            Some(
                match a.features.iter().zip(&b.features).find(|(x, y)| x != y) {
                    Some((x, y)) if x.name == y.name => format!(
                        "feature `{}` is {:?} in one and {:?} in the other",
                        x.name, x.shape, y.shape
                    ),
                    _ => format!("features {:?} vs {:?}", names(a), names(b)),
                },
            )
        } else if first_chunks.spec != chunks.spec {
            Some("the chunk specs (dpdata/chunks.json `spec`) differ".into())
        } else {
            None
        }
    }

    /// A difference of config or of being a shard.
    fn provenance_mismatch(&self, first: &Part) -> Option<String> {
        if first.manifest.config_hash != self.manifest.config_hash {
            Some(format!(
                "the ingest configs differ (config_hash {} vs {})",
                first.manifest.config_hash, self.manifest.config_hash
            ))
        } else if first.manifest.shard.map(|s| s.count) != self.manifest.shard.map(|s| s.count) {
            Some(
                "one is a shard of a sharded ingest and the other is not (or of another count)"
                    .into(),
            )
        } else {
            None
        }
    }
}

/// One input of the merged dataset, and where its episodes' origins come from.
struct MergedInput {
    record: InputRecord,
    report: InputReport,
}

/// The first part with episodes (every part but an empty shard has some).
fn first_with_episodes(parts: &[Part]) -> Result<&Part> {
    parts
        .iter()
        .find(|p| p.data.is_some())
        .ok_or_else(|| Error::input(&parts[0].path, "every dataset given is an empty shard"))
}

/// Merges the datasets of `request.parts` into `request.out`; gives the merged dataset's report
/// (that of an ingest of every part's inputs).
pub fn merge(request: &MergeRequest) -> Result<IngestReport> {
    let parts = request
        .parts
        .par_iter()
        .map(|p| Part::open(p))
        .collect::<Result<Vec<_>>>()?;
    merge_parts(parts, &request.out, request.overwrite)
}

/// Merges the opened `parts`, in order (shards in any order), into `out` (see [`merge`]).
pub fn merge_parts(mut parts: Vec<Part>, out: &Path, overwrite: bool) -> Result<IngestReport> {
    let Some(first_path) = parts.first().map(|p| p.path.clone()) else {
        return Err(Error::input(out, "no datasets to merge"));
    };
    let reference = first_with_episodes(&parts)?;
    if let Some(error) = parts.iter().find_map(|p| p.mismatch(reference)) {
        return Err(error);
    }
    if let Some(count) = parts[0].manifest.shard.map(|s| s.count) {
        parts.sort_by_key(|p| p.manifest.shard.map(|s| s.index));
        let indices: Vec<usize> = parts
            .iter()
            .filter_map(|p| p.manifest.shard.map(|s| s.index))
            .collect();
        if indices != (0..count).collect::<Vec<_>>() {
            return Err(Error::input(
                &first_path,
                format!(
                    "the shards given are {indices:?} of {count}: merge every shard once, 0 to {}",
                    count - 1
                ),
            ));
        }
    }
    // Each part's inputs, keyed by their place in the merged list.
    let mut inputs: BTreeMap<(usize, usize), MergedInput> = BTreeMap::new();
    let mut keys: Vec<Vec<(usize, usize)>> = Vec::with_capacity(parts.len());
    for (p, part) in parts.iter().enumerate() {
        let mut part_keys = Vec::with_capacity(part.manifest.inputs.len());
        for (local, (record, report)) in part.manifest.inputs.iter().zip(&part.inputs).enumerate() {
            // A shard's input is where the ingest had it; another dataset's inputs follow the last part's.
            let key = match record.position {
                Some(position) => (0, position),
                None => (p + 1, local),
            };
            let record = InputRecord {
                position: None,
                ..record.clone()
            };
            match inputs.get_mut(&key) {
                None => {
                    inputs.insert(
                        key,
                        MergedInput {
                            record,
                            report: report.clone(),
                        },
                    );
                }
                // A dataset input split across shards.
                Some(merged) if merged.record == record => {
                    merged.report.episodes += report.episodes;
                    merged.report.frames += report.frames;
                    merged.report.truncated |= report.truncated;
                }
                Some(merged) => {
                    return Err(Error::input(
                        &part.path,
                        format!(
                            "input {} is {} (sha256 {}) here and {} (sha256 {}) in another shard",
                            key.1,
                            record.path,
                            record.sha256,
                            merged.record.path,
                            merged.record.sha256
                        ),
                    ))
                }
            }
            part_keys.push(key);
        }
        keys.push(part_keys);
    }
    let rank: BTreeMap<(usize, usize), usize> =
        inputs.keys().enumerate().map(|(i, k)| (*k, i)).collect();

    // Every episode: (its input's place, its index in that input, part, index in the part).
    let mut order: Vec<((usize, usize), usize, usize, usize)> = Vec::new();
    for (p, part) in parts.iter().enumerate() {
        for entry in &part.manifest.episodes {
            let key = *keys[p].get(entry.origin.input).ok_or_else(|| {
                Error::input(
                    &part.path,
                    format!(
                        "episode {} comes from input {}, which its manifest does not list",
                        entry.episode_index, entry.origin.input
                    ),
                )
            })?;
            order.push((key, entry.origin.source_episode, p, entry.episode_index));
        }
        let listed = part.data.as_ref().map_or(0, |(d, _)| d.episodes.len());
        if part.manifest.episodes.len() != listed {
            return Err(Error::input(
                &part.path,
                format!(
                    "its manifest lists {} episodes and meta/episodes {}",
                    part.manifest.episodes.len(),
                    listed
                ),
            ));
        }
    }
    order.sort();

    let first = first_with_episodes(&parts)?;
    let mut writer = DatasetWriter::create(
        out,
        first.dataset()?.spec.clone(),
        Some(&first.manifest.config.chunks),
        overwrite,
    )?
    .with_output(&first.manifest.config.output)?;
    let mut readers: Vec<_> = parts
        .iter()
        .map(|p| p.data.as_ref().map(|(d, _)| d.reader()))
        .collect();
    let mut batch: Vec<Episode> = Vec::with_capacity(WRITE_BATCH);
    let mut start = 0;
    while start < order.len() {
        // A run of consecutive episodes of one part, read together.
        let (_, _, p, first_episode) = order[start];
        let run = order[start..]
            .iter()
            .enumerate()
            .take_while(|(i, o)| o.2 == p && o.3 == first_episode + i)
            .count();
        let part = &parts[p];
        let reader = readers[p]
            .as_mut()
            .ok_or_else(|| Error::input(&part.path, "holds no episodes"))?;
        reader.read_range(
            first_episode..first_episode + run,
            0,
            |mut episode: Episode| -> Result<()> {
                let (key, _, _, index) = order[start];
                let entry = part
                    .manifest
                    .episodes
                    .iter()
                    .find(|e| e.episode_index == index)
                    .ok_or_else(|| {
                        Error::input(
                            &part.path,
                            format!("its manifest does not list episode {index}"),
                        )
                    })?;
                episode.origin = entry.origin.clone();
                episode.origin.input = rank[&key];
                start += 1;
                batch.push(episode);
                if batch.len() == WRITE_BATCH {
                    writer.write_episodes(std::mem::take(&mut batch))?;
                }
                Ok(())
            },
        )?;
    }
    writer.write_episodes(batch)?;

    let mut reports = InputReportsWriter::new()?;
    for input in inputs.values() {
        reports.push(&input.report)?;
    }
    let (config, seeds) = (first.manifest.config.clone(), first.manifest.seeds.clone());
    let mut report = IngestReport {
        episodes: reports.episodes(),
        frames: reports.frames(),
        inputs: reports.finish()?,
        chunk_rows: 0,
        skipped: parts.iter().flat_map(|p| p.skipped.clone()).collect(),
    };
    let provenance = Provenance {
        config,
        inputs: inputs.into_values().map(|i| i.record).collect(),
        seeds,
        report: &mut report,
        lineages: Vec::new(),
        augment: None,
        shard: None,
    };
    writer.finish(Some(provenance))?;
    Ok(report)
}
