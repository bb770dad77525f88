//! Training chunks written as a dataset's episodes are, in memory that does not grow with the
//! dataset. Pass 1, as each episode arrives: its windows are cut and measured (the mergeable stats
//! are merged in episode order) and its vectors are spilled to a file beside the output. Pass 2, at
//! the end: the normalizers are fitted on the merged stats, and the spilled episodes are read back a
//! batch at a time, cut again, normalized and written one row group each.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::build::{cut_episode, ChunkNormalizers, ChunkSpec, ChunkStats, ChunkSummary};
use super::table::ChunkTableWriter;
use super::EpisodeVectors;
use crate::config::NormalizeConfig;
use crate::{Error, Result};

/// Spilled episodes read back, cut and normalized in parallel, this many at a time in pass 2.
pub const CHUNK_BATCH: usize = 64;

/// Cuts chunks from episodes as they are written, and writes the normalized table at the end.
pub struct ChunkWriter {
    spec: ChunkSpec,
    normalize: NormalizeConfig,
    stats: ChunkStats,
    spill: BufWriter<File>,
    spill_path: PathBuf,
    episodes: usize,
}

impl ChunkWriter {
    /// Starts a chunk table for rows cut by `spec`; episodes are spilled to `spill_path` (a file in
    /// the staged output, removed by [`ChunkWriter::finish`]).
    pub fn create(
        spec: ChunkSpec,
        normalize: NormalizeConfig,
        spill_path: &Path,
    ) -> Result<ChunkWriter> {
        if let Some(folder) = spill_path.parent() {
            std::fs::create_dir_all(folder).map_err(|e| Error::io(folder, e))?;
        }
        let file = File::create(spill_path).map_err(|e| Error::io(spill_path, e))?;
        Ok(ChunkWriter {
            stats: ChunkStats::new(&spec),
            spec,
            normalize,
            spill: BufWriter::new(file),
            spill_path: spill_path.to_path_buf(),
            episodes: 0,
        })
    }

    /// The spec the rows are cut by.
    pub fn spec(&self) -> &ChunkSpec {
        &self.spec
    }

    /// Episodes pushed so far.
    pub fn episodes(&self) -> usize {
        self.episodes
    }

    /// Takes the next episodes in order: their stats merged, their vectors spilled.
    pub fn push(&mut self, episodes: &[EpisodeVectors]) -> Result<()> {
        let stats: Vec<ChunkStats> = episodes
            .par_iter()
            .map(|e| cut_episode(&self.spec, e).stats)
            .collect();
        for (episode, stats) in episodes.iter().zip(&stats) {
            self.stats.merge(stats);
            spill(&mut self.spill, episode).map_err(|e| Error::io(&self.spill_path, e))?;
        }
        self.episodes += episodes.len();
        Ok(())
    }

    /// Fits the normalizers and writes the table's files to `folder`, each row weighted by its
    /// episode's entry of `weights` when given (one per episode).
    pub fn finish(self, folder: &Path, weights: Option<&[f64]>) -> Result<ChunkSummary> {
        if let Some(weights) = weights {
            if weights.len() != self.episodes {
                return Err(Error::invalid(
                    "episode weights",
                    format!("{} weights for {} episodes", weights.len(), self.episodes),
                ));
            }
        }
        let spill_path = self.spill_path;
        // Flushed and closed before it is read back.
        self.spill
            .into_inner()
            .map(drop)
            .map_err(|e| Error::io(&spill_path, e.into_error()))?;
        let normalizers = ChunkNormalizers::fit(self.normalize, &self.stats);
        let mut table = ChunkTableWriter::create(folder, &self.spec, weights.is_some())?;
        let mut reader =
            BufReader::new(File::open(&spill_path).map_err(|e| Error::io(&spill_path, e))?);
        let mut rows = 0;
        let mut left = self.episodes;
        while left > 0 {
            let batch = (0..left.min(CHUNK_BATCH))
                .map(|_| unspill(&mut reader))
                .collect::<std::io::Result<Vec<_>>>()
                .map_err(|e| Error::io(&spill_path, e))?;
            left -= batch.len();
            let cut: Vec<_> = batch
                .par_iter()
                .map(|episode| cut_episode(&self.spec, episode).normalized(&normalizers))
                .collect();
            for mut episode_rows in cut {
                if let Some(weights) = weights {
                    episode_rows.weight = episode_rows
                        .episode_index
                        .iter()
                        .map(|e| weights[*e as usize] as f32)
                        .collect();
                }
                rows += episode_rows.len();
                table.write_episode(episode_rows)?;
            }
        }
        let files = table.close()?;
        std::fs::remove_file(&spill_path).map_err(|e| Error::io(&spill_path, e))?;
        Ok(ChunkSummary {
            spec: self.spec,
            stats: self.stats,
            normalizers,
            rows,
            weighted: weights.is_some(),
            files,
        })
    }
}

/// Appends one episode's vectors: episode index, first frame index, length, the observation and
/// action values (counts first), little-endian.
fn spill(out: &mut impl Write, episode: &EpisodeVectors) -> std::io::Result<()> {
    out.write_all(&episode.episode_index.to_le_bytes())?;
    out.write_all(&episode.from_index.to_le_bytes())?;
    out.write_all(&(episode.length as u64).to_le_bytes())?;
    for values in [&episode.obs, &episode.action] {
        out.write_all(&(values.len() as u64).to_le_bytes())?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        out.write_all(&bytes)?;
    }
    Ok(())
}

/// Reads back one episode [`spill`] wrote.
fn unspill(input: &mut impl Read) -> std::io::Result<EpisodeVectors> {
    let mut word = [0u8; 8];
    let mut next = |input: &mut dyn Read| -> std::io::Result<u64> {
        input.read_exact(&mut word)?;
        Ok(u64::from_le_bytes(word))
    };
    let episode_index = next(input)? as i64;
    let from_index = next(input)? as i64;
    let length = next(input)? as usize;
    let mut values = || -> std::io::Result<Vec<f32>> {
        let n = next(input)? as usize;
        let mut bytes = vec![0u8; n * 4];
        input.read_exact(&mut bytes)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    };
    let obs = values()?;
    let action = values()?;
    Ok(EpisodeVectors {
        episode_index,
        from_index,
        length,
        obs,
        action,
    })
}
