//! Training data: the chunk rows of a dpdata dataset, split into train and validation episodes by
//! seed (diffusion_policy's `get_val_mask` rule) and served in seeded shuffled batches.

use std::path::Path;

use dpdata_schemas::chunk::table::{read_chunk_rows, ChunksFile};
use dpdata_schemas::rng::Rng;

use crate::{Error, Result};

/// The normalized chunk rows of a dataset with their spec and normalizers.
#[derive(Debug, Clone)]
pub struct ChunkData {
    /// `dpdata/chunks.json`.
    pub file: ChunksFile,
    /// Episode of each row.
    pub episode_index: Vec<i64>,
    /// Current frame of each row.
    pub frame_index: Vec<i64>,
    /// `rows x (To * obs_dim)`, normalized.
    pub obs: Vec<f32>,
    /// `rows x (Tp * action_dim)`, normalized encoded actions.
    pub action: Vec<f32>,
}

impl ChunkData {
    /// Reads `DATASET/dpdata/chunks.json` and its parquet files.
    pub fn open(dataset: &Path) -> Result<ChunkData> {
        let json = dataset.join("dpdata/chunks.json");
        if !json.is_file() {
            return Err(Error::Invalid(format!(
                "{}: no dpdata/chunks.json; `dpdata ingest` writes it (is this a dpdata dataset?)",
                dataset.display()
            )));
        }
        let file = ChunksFile::read(&json)?;
        let mut data = ChunkData {
            file,
            episode_index: Vec::new(),
            frame_index: Vec::new(),
            obs: Vec::new(),
            action: Vec::new(),
        };
        for name in data.file.files.clone() {
            let rows = read_chunk_rows(&dataset.join(&name))?;
            data.episode_index.extend(rows.episode_index);
            data.frame_index.extend(rows.frame_index);
            data.obs.extend(rows.obs);
            data.action.extend(rows.action);
        }
        if data.episode_index.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: the dataset has no chunk rows (episodes shorter than the action horizon?)",
                dataset.display()
            )));
        }
        Ok(data)
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.episode_index.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.episode_index.is_empty()
    }

    /// Width of one stacked observation (the global condition).
    pub fn obs_width(&self) -> usize {
        self.file.spec.obs_horizon * self.file.spec.obs_dim
    }

    /// Tp.
    pub fn horizon(&self) -> usize {
        self.file.spec.pred_horizon
    }

    /// Values per action step.
    pub fn action_dim(&self) -> usize {
        self.file.spec.codec.action_dim
    }

    /// The row whose current observation is `frame` of `episode`.
    pub fn find(&self, episode: i64, frame: i64) -> Result<usize> {
        self.episode_index
            .iter()
            .zip(&self.frame_index)
            .position(|(e, f)| *e == episode && *f == frame)
            .ok_or_else(|| {
                let frames = self
                    .episode_index
                    .iter()
                    .zip(&self.frame_index)
                    .filter(|(e, _)| **e == episode)
                    .map(|(_, f)| *f);
                match (frames.clone().min(), frames.max()) {
                    (Some(lo), Some(hi)) => Error::Invalid(format!(
                        "episode {episode} has chunk rows for frames {lo}..={hi}, not {frame}"
                    )),
                    _ => Error::Invalid(format!("the dataset has no episode {episode}")),
                }
            })
    }

    /// The normalized stacked observation of `row`.
    pub fn obs_row(&self, row: usize) -> &[f32] {
        let w = self.obs_width();
        &self.obs[row * w..(row + 1) * w]
    }

    /// The normalized action chunk of `row`.
    pub fn action_row(&self, row: usize) -> &[f32] {
        let w = self.horizon() * self.action_dim();
        &self.action[row * w..(row + 1) * w]
    }

    /// The distinct episodes, ascending.
    pub fn episodes(&self) -> Vec<i64> {
        let mut episodes = self.episode_index.clone();
        episodes.sort_unstable();
        episodes.dedup();
        episodes
    }
}

/// Validation episodes: `min(max(1, round(n * ratio)), n - 1)` of them chosen by `seed` (none when
/// the ratio is 0 or there is a single episode).
pub fn validation_episodes(episodes: &[i64], ratio: f64, seed: u64) -> Vec<i64> {
    let n = episodes.len();
    if ratio <= 0.0 || n < 2 {
        return Vec::new();
    }
    let count = ((n as f64 * ratio).round() as usize).max(1).min(n - 1);
    let mut order: Vec<i64> = episodes.to_vec();
    shuffle(&mut order, &mut Rng::new(seed));
    let mut chosen = order[..count].to_vec();
    chosen.sort_unstable();
    chosen
}

/// Fisher-Yates shuffle with our seeded generator.
pub fn shuffle<T>(items: &mut [T], rng: &mut Rng) {
    for i in (1..items.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        items.swap(i, j);
    }
}

/// Row indices of the train and validation splits.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// Training rows.
    pub train: Vec<usize>,
    /// Validation rows.
    pub val: Vec<usize>,
    /// The validation episodes.
    pub val_episodes: Vec<i64>,
}

impl Split {
    /// Splits `data` by episode.
    pub fn new(data: &ChunkData, ratio: f64, seed: u64) -> Split {
        let val_episodes = validation_episodes(&data.episodes(), ratio, seed);
        let (mut train, mut val) = (Vec::new(), Vec::new());
        for (row, episode) in data.episode_index.iter().enumerate() {
            if val_episodes.binary_search(episode).is_ok() {
                val.push(row);
            } else {
                train.push(row);
            }
        }
        Split {
            train,
            val,
            val_episodes,
        }
    }
}

/// The rows of optimizer step `step`: epochs of `rows` reshuffled by `(seed, epoch)`, cut into batches
/// of `batch` (the last batch of an epoch may be short, as `drop_last = False`).
pub fn batch_rows(rows: &[usize], batch: usize, seed: u64, step: usize) -> Vec<usize> {
    let per_epoch = rows.len().div_ceil(batch);
    let (epoch, index) = (step / per_epoch, step % per_epoch);
    let mut order = rows.to_vec();
    shuffle(
        &mut order,
        &mut Rng::new(seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)),
    );
    let start = index * batch;
    order[start..(start + batch).min(order.len())].to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_follows_the_get_val_mask_counts() {
        let episodes: Vec<i64> = (0..206).collect();
        assert_eq!(validation_episodes(&episodes, 0.02, 42).len(), 4);
        assert_eq!(validation_episodes(&episodes[..40], 0.02, 42).len(), 1);
        assert_eq!(validation_episodes(&episodes[..2], 0.9, 42).len(), 1);
        assert!(validation_episodes(&episodes[..1], 0.5, 42).is_empty());
        assert_eq!(
            validation_episodes(&episodes, 0.02, 42),
            validation_episodes(&episodes, 0.02, 42)
        );
        assert_ne!(
            validation_episodes(&episodes, 0.1, 1),
            validation_episodes(&episodes, 0.1, 2)
        );
    }

    #[test]
    fn batches_cover_every_row_once_per_epoch() {
        let rows: Vec<usize> = (0..10).collect();
        let mut seen: Vec<usize> = (0..4).flat_map(|s| batch_rows(&rows, 3, 7, s)).collect();
        assert_eq!(batch_rows(&rows, 3, 7, 3).len(), 1);
        seen.sort_unstable();
        assert_eq!(seen, rows);
        assert_ne!(batch_rows(&rows, 3, 7, 0), batch_rows(&rows, 3, 7, 4));
    }
}
