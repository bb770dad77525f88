//! Writes a complete dpdata dataset: the LeRobot v3.0 part plus `dpdata/` (manifest, chunks, report),
//! staged and renamed into place.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::atomic::StagedDir;
use crate::chunk::stream::ChunkWriter;
use crate::chunk::table::ChunksFile;
use crate::chunk::{ChunkSpec, ChunkSummary, EpisodeVectors};
use crate::config::{ChunkConfig, Config, ImageStorage, OutputConfig};
use crate::episode::{DatasetSpec, Episode};
use crate::lerobot::info::write_json_pretty;
use crate::lerobot::{LeRobotWriter, PreparedEpisode};
use crate::manifest::{
    EpisodeProvenance, InputRecord, Lineage, Manifest, ShardRecord, MANIFEST_FORMAT,
};
use crate::{Error, Result};

/// Relative path of the chunk table's folder.
pub const CHUNKS_DIR: &str = "dpdata/chunks";

/// Relative path of the episodes spilled for the chunk table's second pass (removed before the
/// dataset is moved into place).
const CHUNKS_SPILL: &str = "dpdata/chunks/episodes.spill";

/// What `dpdata/` records besides the chunks.
#[derive(Debug, Clone)]
pub struct Provenance<R = serde_json::Value> {
    /// The normalized config.
    pub config: Config,
    /// Every input.
    pub inputs: Vec<InputRecord>,
    /// Seeds by purpose.
    pub seeds: std::collections::BTreeMap<String, u64>,
    /// The command's report, written to `dpdata/report.json` (with `chunk_rows` filled in).
    pub report: R,
    /// Each episode's lineage, in episode order; empty when every episode is an original.
    pub lineages: Vec<Lineage>,
    /// The augment record of `manifest.json` (augmented datasets only).
    pub augment: Option<serde_json::Value>,
    /// The shard record of `manifest.json` (shards of a sharded ingest only).
    pub shard: Option<ShardRecord>,
}

/// A command's report, as `dpdata/report.json` keeps it: serialized straight to the file (never
/// through a JSON tree), once it knows how many chunk rows were written.
pub trait DatasetReport: Serialize {
    /// Records the chunk rows written.
    fn set_chunk_rows(&mut self, rows: usize);
}

/// A report built as JSON gets a top-level `chunk_rows`.
impl DatasetReport for serde_json::Value {
    fn set_chunk_rows(&mut self, rows: usize) {
        if let Some(object) = self.as_object_mut() {
            object.insert("chunk_rows".into(), rows.into());
        }
    }
}

/// A report the caller keeps.
impl<T: DatasetReport> DatasetReport for &mut T {
    fn set_chunk_rows(&mut self, rows: usize) {
        (**self).set_chunk_rows(rows);
    }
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

    /// Stores the camera features as `output` says: PNG frames in the data parquet (the default),
    /// or LeRobot's video files. Before the first episode.
    pub fn with_output(mut self, output: &OutputConfig) -> Result<DatasetWriter> {
        if output.images == ImageStorage::Video {
            self.lerobot.store_cameras_as_video(output.video.clone())?;
        }
        Ok(self)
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

    /// A folder on the output's disk for scratch files (they must be gone before [`DatasetWriter::finish`]).
    pub fn scratch_folder(&self) -> &Path {
        self.staged.path()
    }

    /// Writes the metadata (and chunks with their provenance) and moves the dataset into place.
    pub fn finish<R: DatasetReport>(
        self,
        provenance: Option<Provenance<R>>,
    ) -> Result<WrittenDataset> {
        let root = self.staged.path().to_path_buf();
        if self.chunking.is_some() && provenance.is_none() {
            return Err(Error::invalid(
                "dataset",
                "a chunked dataset needs its provenance (config, inputs)",
            ));
        }
        let chunking = self.chunking;
        let table = root.join(CHUNKS_DIR);
        // The LeRobot metadata and the training chunks are independent: write them side by side.
        let (written, chunks) = rayon::join(
            || self.lerobot.finish(),
            move || -> Result<Option<ChunkSummary>> {
                let Some(chunking) = chunking else {
                    return Ok(None);
                };
                let set = chunking
                    .writer
                    .finish(&table, chunking.weights.as_deref())?;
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
            let files = set
                .files
                .iter()
                .map(|f| format!("{CHUNKS_DIR}/{f}"))
                .collect();
            let chunks = ChunksFile::new(&set, files);
            write_json_pretty(&dpdata.join("chunks.json"), &chunks)?;
            let episodes = written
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
                .collect();
            write_provenance(&dpdata, provenance, episodes, chunk_rows)?;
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

/// Writes `dpdata/manifest.json` (with `episodes`) and `dpdata/report.json` (with `chunk_rows`) into
/// the folder `dpdata`.
fn write_provenance<R: DatasetReport>(
    dpdata: &Path,
    provenance: Provenance<R>,
    episodes: Vec<EpisodeProvenance>,
    chunk_rows: usize,
) -> Result<()> {
    let manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        dpdata_version: env!("CARGO_PKG_VERSION").into(),
        config_hash: provenance.config.hash(),
        config: provenance.config,
        inputs: provenance.inputs,
        episodes,
        seeds: provenance.seeds,
        augment: provenance.augment,
        shard: provenance.shard,
    };
    write_json_pretty(&dpdata.join("manifest.json"), &manifest)?;
    let mut report = provenance.report;
    report.set_chunk_rows(chunk_rows);
    write_json_pretty(&dpdata.join("report.json"), &report)
}

/// Writes, at `target`, the shard of a sharded ingest that holds none of its inputs: only
/// `dpdata/manifest.json` (its shard record and config, no inputs, no episodes) and
/// `dpdata/report.json`, so every shard of a job array completes and `dpdata merge` takes them all.
pub fn write_empty_shard<R: DatasetReport>(
    target: &Path,
    overwrite: bool,
    provenance: Provenance<R>,
) -> Result<PathBuf> {
    let staged = StagedDir::create(target, overwrite)?;
    let dpdata = staged.path().join("dpdata");
    std::fs::create_dir_all(&dpdata).map_err(|e| Error::io(&dpdata, e))?;
    write_provenance(&dpdata, provenance, Vec::new(), 0)?;
    staged.commit()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chunk::table::read_chunk_rows;
    use crate::episode::{Column, EpisodeOrigin, FeatureSpec};
    use crate::lerobot::info::EPISODES_PER_FILE;
    use crate::lerobot::LeRobotDataset;

    /// Episode `index`: `length` frames whose state and action encode the episode and the frame.
    fn episode(index: usize, length: usize) -> Episode {
        let values = |offset: f32| -> Vec<f32> {
            (0..length)
                .flat_map(|t| [index as f32 + offset, t as f32])
                .collect()
        };
        Episode {
            task: format!("task {}", index % 3),
            length,
            columns: vec![Column::Vector(values(0.0)), Column::Vector(values(0.5))],
            origin: EpisodeOrigin {
                input: 0,
                source_episode: index,
                from_frame: 0,
                to_frame: length,
            },
        }
    }

    #[test]
    fn files_roll_at_a_thousand_episodes_and_read_back_whole() {
        let spec = DatasetSpec::new(
            10,
            vec![
                FeatureSpec::vector("observation.state", 2, None),
                FeatureSpec::vector("action", 2, None),
            ],
        );
        let config = Config::default();
        let dir = tempfile::tempdir().expect("tempdir");
        let target = dir.path().join("out");
        let mut writer =
            DatasetWriter::create(&target, spec, Some(&config.chunks), false).expect("writer");
        let count = EPISODES_PER_FILE + 5;
        let length = |i: usize| 20 + i % 7;
        for i in 0..count {
            writer
                .write_episodes(vec![episode(i, length(i))])
                .expect("write");
        }
        let provenance = Provenance {
            config,
            inputs: Vec::new(),
            seeds: Default::default(),
            report: serde_json::json!({}),
            lineages: Vec::new(),
            augment: None,
            shard: None,
        };
        let written = writer.finish(Some(provenance)).expect("finish");
        assert_eq!(written.episodes, count);
        let files_in = |folder: &str| {
            let mut names: Vec<String> = std::fs::read_dir(target.join(folder))
                .expect("folder")
                .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
                .collect();
            names.sort();
            names
        };
        let two = ["file-000.parquet", "file-001.parquet"];
        assert_eq!(files_in("data/chunk-000"), two);
        assert_eq!(files_in("meta/episodes/chunk-000"), two);
        assert_eq!(files_in("dpdata/chunks"), two);

        // Every episode reads back from the file it was written to, with its values.
        let dataset = LeRobotDataset::open(&target).expect("open");
        assert_eq!(dataset.episodes.len(), count);
        for (i, entry) in dataset.episodes.iter().enumerate() {
            let file = if i < EPISODES_PER_FILE {
                two[0]
            } else {
                two[1]
            };
            assert!(
                entry.data_file.ends_with(file),
                "{i}: {:?}",
                entry.data_file
            );
        }
        let mut read = 0;
        dataset
            .read_episodes(0, |e: Episode| -> Result<()> {
                let expected = episode(read, length(read));
                assert_eq!(e.length, expected.length);
                assert_eq!(e.columns, expected.columns, "episode {read}");
                read += 1;
                Ok(())
            })
            .expect("read");
        assert_eq!(read, count);

        // The chunk table lists both files, and the second holds the last episodes' rows.
        let chunks = ChunksFile::read(&target.join("dpdata/chunks.json")).expect("chunks.json");
        assert_eq!(
            chunks.files,
            [
                "dpdata/chunks/file-000.parquet",
                "dpdata/chunks/file-001.parquet"
            ]
        );
        let first = read_chunk_rows(&target.join(&chunks.files[0])).expect("rows");
        let second = read_chunk_rows(&target.join(&chunks.files[1])).expect("rows");
        assert_eq!(first.len() + second.len(), chunks.rows);
        let last_episodes: std::collections::BTreeSet<i64> =
            second.episode_index.iter().copied().collect();
        assert_eq!(
            last_episodes,
            (EPISODES_PER_FILE as i64..count as i64).collect()
        );
        assert_eq!(
            first.episode_index.last(),
            Some(&(EPISODES_PER_FILE as i64 - 1))
        );
    }
}
