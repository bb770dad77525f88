//! Writes a complete dpdata dataset: the LeRobot v3.0 part plus `dpdata/` (manifest, chunks, report),
//! staged and renamed into place.

use std::path::{Path, PathBuf};

use crate::atomic::StagedDir;
use crate::chunk::stream::ChunkWriter;
use crate::chunk::table::ChunksFile;
use crate::chunk::{ChunkSpec, ChunkSummary, EpisodeVectors};
use crate::config::{ChunkConfig, Config};
use crate::episode::{DatasetSpec, Episode};
use crate::lerobot::info::write_json_pretty;
use crate::lerobot::{LeRobotWriter, PreparedEpisode};
use crate::manifest::{EpisodeProvenance, InputRecord, Lineage, Manifest, MANIFEST_FORMAT};
use crate::{Error, Result};

/// Relative path of the chunk table.
pub const CHUNKS_PARQUET: &str = "dpdata/chunks/file-000.parquet";

/// Relative path of the episodes spilled for the chunk table's second pass (removed before the
/// dataset is moved into place).
const CHUNKS_SPILL: &str = "dpdata/chunks/episodes.spill";

/// What `dpdata/` records besides the chunks.
#[derive(Debug, Clone)]
pub struct Provenance {
    /// The normalized config.
    pub config: Config,
    /// Every input.
    pub inputs: Vec<InputRecord>,
    /// Seeds by purpose.
    pub seeds: std::collections::BTreeMap<String, u64>,
    /// The ingest report, written to `dpdata/report.json` (with `chunk_rows` filled in).
    pub report: serde_json::Value,
    /// Each episode's lineage, in episode order; empty when every episode is an original.
    pub lineages: Vec<Lineage>,
    /// The augment record of `manifest.json` (augmented datasets only).
    pub augment: Option<serde_json::Value>,
}

/// Counts of what was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WrittenDataset {
    /// The final path.
    pub path: PathBuf,
    /// Episodes.
    pub episodes: usize,
    /// Frames.
    pub frames: usize,
    /// Chunk rows (0 without chunks).
    pub chunk_rows: usize,
}

struct Chunking {
    writer: ChunkWriter,
    /// A sampling weight per episode, given to each of its chunk rows.
    weights: Option<Vec<f64>>,
}

/// Streams episodes into a new dataset at a target path.
pub struct DatasetWriter {
    staged: StagedDir,
    lerobot: LeRobotWriter,
    chunking: Option<Chunking>,
    frames: usize,
}

impl DatasetWriter {
    /// Starts a dataset at `target`; with `chunks`, training chunks and `dpdata/` are written too.
    pub fn create(
        target: &Path,
        spec: DatasetSpec,
        chunks: Option<&ChunkConfig>,
        overwrite: bool,
    ) -> Result<DatasetWriter> {
        let chunk_spec = chunks
            .map(|config| ChunkSpec::resolve(config, &spec).map(|s| (s, config.normalize)))
            .transpose()?;
        let staged = StagedDir::create(target, overwrite)?;
        let chunking = match chunk_spec {
            Some((chunk_spec, normalize)) => {
                let spill = staged.path().join(CHUNKS_SPILL);
                Some(Chunking {
                    writer: ChunkWriter::create(chunk_spec, normalize, &spill)?,
                    weights: None,
                })
            }
            None => None,
        };
        let lerobot = LeRobotWriter::create(staged.path(), spec)?;
        Ok(DatasetWriter {
            staged,
            lerobot,
            chunking,
            frames: 0,
        })
    }

    /// Appends episodes in order.
    pub fn write_episodes(&mut self, episodes: Vec<Episode>) -> Result<()> {
        let prepared = PreparedEpisode::all(self.lerobot.spec(), episodes)?;
        self.write_prepared(prepared)
    }

    /// Appends episodes prepared (validated, stats computed) elsewhere, in order.
    pub fn write_prepared(&mut self, episodes: Vec<PreparedEpisode>) -> Result<()> {
        if let Some(chunking) = &mut self.chunking {
            let spec = self.lerobot.spec();
            let mut vectors = Vec::with_capacity(episodes.len());
            for prepared in &episodes {
                let episode = prepared.episode();
                vectors.push(episode_vectors(
                    spec,
                    chunking.writer.spec(),
                    episode,
                    chunking.writer.episodes() + vectors.len(),
                    self.frames,
                )?);
                self.frames += episode.length;
            }
            chunking.writer.push(&vectors)?;
        } else {
            self.frames += episodes.iter().map(|e| e.episode().length).sum::<usize>();
        }
        self.lerobot.write_prepared(episodes)
    }

    /// Gives every chunk row of episode `i` the sampling weight `weights[i]` (a `weight` column the
    /// trainer draws batches by); one weight per episode written, checked at [`DatasetWriter::finish`].
    pub fn weigh_episodes(&mut self, weights: Vec<f64>) -> Result<()> {
        if let Some(bad) = weights.iter().find(|w| !w.is_finite() || **w < 0.0) {
            return Err(Error::invalid(
                "episode weights",
                format!("{bad} is not a finite weight >= 0"),
            ));
        }
        match &mut self.chunking {
            Some(chunking) => {
                chunking.weights = Some(weights);
                Ok(())
            }
            None => Err(Error::invalid(
                "episode weights",
                "the dataset has no chunk rows to weigh",
            )),
        }
    }

    /// The spec every episode must follow.
    pub fn spec(&self) -> &DatasetSpec {
        self.lerobot.spec()
    }

    /// Writes the metadata (and chunks with their provenance) and moves the dataset into place.
    pub fn finish(self, provenance: Option<Provenance>) -> Result<WrittenDataset> {
        let root = self.staged.path().to_path_buf();
        if self.chunking.is_some() && provenance.is_none() {
            return Err(Error::invalid(
                "dataset",
                "a chunked dataset needs its provenance (config, inputs)",
            ));
        }
        let chunking = self.chunking;
        let parquet = root.join(CHUNKS_PARQUET);
        // The LeRobot metadata and the training chunks are independent: write them side by side.
        let (written, chunks) = rayon::join(
            || self.lerobot.finish(),
            move || -> Result<Option<ChunkSummary>> {
                let Some(chunking) = chunking else {
                    return Ok(None);
                };
                let set = chunking
                    .writer
                    .finish(&parquet, chunking.weights.as_deref())?;
                Ok(Some(set))
            },
        );
        let written = written?;
        let mut chunk_rows = 0;
        if let (Some(set), Some(provenance)) = (chunks?, provenance) {
            chunk_rows = set.rows;
            let dpdata = root.join("dpdata");
            if !provenance.lineages.is_empty() && provenance.lineages.len() != written.len() {
                return Err(Error::invalid(
                    "dataset",
                    format!(
                        "{} lineages for {} episodes",
                        provenance.lineages.len(),
                        written.len()
                    ),
                ));
            }
            let chunks = ChunksFile::new(&set, vec![CHUNKS_PARQUET.into()]);
            let json = serde_json::to_value(&chunks)
                .map_err(|e| Error::json(dpdata.join("chunks.json"), e))?;
            write_json_pretty(&dpdata.join("chunks.json"), &json)?;
            let manifest = Manifest {
                format: MANIFEST_FORMAT.into(),
                dpdata_version: env!("CARGO_PKG_VERSION").into(),
                config_hash: provenance.config.hash(),
                config: provenance.config,
                inputs: provenance.inputs,
                episodes: written
                    .iter()
                    .enumerate()
                    .map(|(i, e)| EpisodeProvenance {
                        episode_index: e.episode_index,
                        origin: e.origin.clone(),
                        lineage: provenance
                            .lineages
                            .get(i)
                            .cloned()
                            .unwrap_or_else(Lineage::original),
                    })
                    .collect(),
                seeds: provenance.seeds,
                augment: provenance.augment,
            };
            let json = serde_json::to_value(&manifest)
                .map_err(|e| Error::json(dpdata.join("manifest.json"), e))?;
            write_json_pretty(&dpdata.join("manifest.json"), &json)?;
            let mut report = provenance.report;
            if let Some(object) = report.as_object_mut() {
                object.insert("chunk_rows".into(), chunk_rows.into());
            }
            write_json_pretty(&dpdata.join("report.json"), &report)?;
        }
        let episodes = written.len();
        let path = self.staged.commit()?;
        Ok(WrittenDataset {
            path,
            episodes,
            frames: self.frames,
            chunk_rows,
        })
    }
}

/// The stacked observation and action rows of one episode.
fn episode_vectors(
    spec: &DatasetSpec,
    chunk: &ChunkSpec,
    episode: &Episode,
    episode_index: usize,
    from: usize,
) -> Result<EpisodeVectors> {
    let vector = |name: &str| -> Result<&[f32]> {
        spec.feature_index(name)
            .and_then(|i| episode.vector(i))
            .ok_or_else(|| {
                Error::invalid(
                    format!("episode {episode_index}"),
                    format!("no vector feature `{name}`"),
                )
            })
    };
    let n = episode.length;
    let mut obs = Vec::with_capacity(n * chunk.obs_dim);
    let parts = chunk
        .obs_features
        .iter()
        .map(|p| vector(&p.name).map(|v| (v, p.dim)))
        .collect::<Result<Vec<_>>>()?;
    for frame in 0..n {
        for (values, dim) in &parts {
            obs.extend_from_slice(&values[frame * dim..(frame + 1) * dim]);
        }
    }
    Ok(EpisodeVectors {
        episode_index: episode_index as i64,
        from_index: from as i64,
        length: n,
        obs,
        action: vector(&chunk.action_feature)?.to_vec(),
    })
}
