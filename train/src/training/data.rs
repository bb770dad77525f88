//! Training data: the chunk rows of a dpdata dataset, split into train and validation episodes by
//! seed (diffusion_policy's `get_val_mask` rule) and served in seeded shuffled batches.

use std::path::Path;

use dpdata_core::rng::Rng;
use dpdata_schemas::chunk::table::{read_chunk_rows, ChunksFile};

use crate::error::{Error, Result};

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
    /// Sampling weight per row (`dpdata augment`'s balance step), empty when rows weigh the same.
    pub weight: Vec<f32>,
    /// `rows x To` global frame indices of the observed steps (edge frames repeated where the
    /// window is padded): where each row's camera frames are.
    pub obs_index: Vec<i64>,
}

impl ChunkData {
    /// Reads `DATASET/dpdata/chunks.json` and its parquet files.
    pub fn open(dataset: &Path) -> Result<ChunkData> {
        let json = dataset.join("dpdata/chunks.json");
        if !json.is_file() {
            return Err(Error::Dataset {
                path: dataset.to_path_buf(),
                reason:
                    "no dpdata/chunks.json; `dpdata ingest` writes it (is this a dpdata dataset?)"
                        .into(),
            });
        }
        let file = ChunksFile::read(&json)?;
        let mut data = ChunkData {
            file,
            episode_index: Vec::new(),
            frame_index: Vec::new(),
            obs: Vec::new(),
            action: Vec::new(),
            weight: Vec::new(),
            obs_index: Vec::new(),
        };
        for name in data.file.files.clone() {
            let rows = read_chunk_rows(&dataset.join(&name))?;
            data.episode_index.extend(rows.episode_index);
            data.frame_index.extend(rows.frame_index);
            data.obs.extend(rows.obs);
            data.action.extend(rows.action);
            data.weight.extend(rows.weight);
            data.obs_index.extend(rows.obs_index);
        }
        if let Some(bad) = data.weight.iter().find(|w| !w.is_finite() || **w < 0.0) {
            return Err(Error::Dataset {
                path: dataset.to_path_buf(),
                reason: format!("chunk weight {bad} is not a finite number >= 0"),
            });
        }
        if !data.weight.is_empty() && data.weight.len() != data.episode_index.len() {
            return Err(Error::Dataset {
                path: dataset.to_path_buf(),
                reason: format!(
                    "{} chunk weights for {} rows (a weight column in some files only?)",
                    data.weight.len(),
                    data.episode_index.len()
                ),
            });
        }
        if data.episode_index.is_empty() {
            return Err(Error::Dataset {
                path: dataset.to_path_buf(),
                reason: "the dataset has no chunk rows (episodes shorter than the action horizon?)"
                    .into(),
            });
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
                    (Some(first), Some(last)) => Error::Frame {
                        episode,
                        frame,
                        first,
                        last,
                    },
                    _ => Error::Episode { episode },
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
    Rng::new(seed).shuffle(&mut order);
    let mut chosen = order[..count].to_vec();
    chosen.sort_unstable();
    chosen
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
/// of `batch` (the last batch of an epoch may be short, as `drop_last = False`). With `weights` (one
/// per row of the whole table, not all zero over `rows`), an epoch is instead `rows.len()` draws with
/// replacement, each row with probability proportional to its weight (PyTorch's
/// `WeightedRandomSampler`), seeded the same way.
pub fn batch_rows(
    rows: &[usize],
    weights: Option<&[f32]>,
    batch: usize,
    seed: u64,
    step: usize,
) -> Vec<usize> {
    let per_epoch = rows.len().div_ceil(batch);
    let (epoch, index) = (step / per_epoch, step % per_epoch);
    let mut rng = Rng::new(seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let order = match weights {
        Some(weights) => {
            let cumulative: Vec<f64> = rows
                .iter()
                .scan(0.0, |total, r| {
                    *total += f64::from(weights[*r]);
                    Some(*total)
                })
                .collect();
            let total = cumulative.last().copied().unwrap_or(0.0);
            (0..rows.len())
                .map(|_| {
                    let target = rng.uniform() * total;
                    let i = cumulative.partition_point(|c| *c <= target);
                    rows[i.min(rows.len() - 1)]
                })
                .collect()
        }
        None => {
            let mut order = rows.to_vec();
            rng.shuffle(&mut order);
            order
        }
    };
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
        let mut seen: Vec<usize> = (0..4)
            .flat_map(|s| batch_rows(&rows, None, 3, 7, s))
            .collect();
        assert_eq!(batch_rows(&rows, None, 3, 7, 3).len(), 1);
        seen.sort_unstable();
        assert_eq!(seen, rows);
        assert_ne!(
            batch_rows(&rows, None, 3, 7, 0),
            batch_rows(&rows, None, 3, 7, 4)
        );
    }

    #[test]
    fn weighted_batches_draw_rows_per_mode_by_weight_within_two_standard_errors() {
        // 900 rows of mode 0 and 100 of mode 1, weighted so each mode gets half the draws; every
        // row of the table is weighted, the training rows are a subset.
        let weights: Vec<f32> = (0..1000)
            .map(|r| if r < 900 { 0.5 / 900.0 } else { 0.5 / 100.0 })
            .collect();
        let rows: Vec<usize> = (0..1000).filter(|r| r % 10 != 9).collect();
        let expected = {
            let w = |r: &&usize| f64::from(weights[**r]);
            let rare: f64 = rows.iter().filter(|r| **r >= 900).map(|r| w(&r)).sum();
            rare / rows.iter().map(|r| w(&r)).sum::<f64>()
        };
        let batch = 64;
        let per_epoch = rows.len().div_ceil(batch);
        let epoch: Vec<usize> = (0..per_epoch)
            .flat_map(|s| batch_rows(&rows, Some(&weights), batch, 3, s))
            .collect();
        assert_eq!(epoch.len(), rows.len());
        assert!(epoch.iter().all(|r| rows.contains(r)));
        let rare = epoch.iter().filter(|r| **r >= 900).count() as f64 / epoch.len() as f64;
        let se = (expected * (1.0 - expected) / epoch.len() as f64).sqrt();
        assert!(
            (rare - expected).abs() < 2.0 * se,
            "rare-mode share {rare:.4}, expected {expected:.4} +- {:.4}",
            2.0 * se
        );
        assert!((expected - 0.5).abs() < 0.01, "{expected}");
        assert_eq!(
            batch_rows(&rows, Some(&weights), batch, 3, 5),
            batch_rows(&rows, Some(&weights), batch, 3, 5)
        );
        assert_ne!(
            batch_rows(&rows, Some(&weights), batch, 3, 5),
            batch_rows(&rows, Some(&weights), batch, 4, 5)
        );
    }
}
