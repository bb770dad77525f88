//! Cuts episodes into training chunks: windows, action representation, stats on the encoded values,
//! normalization.

use serde::{Deserialize, Serialize};

use super::action::ActionCodec;
use super::normalize::Normalizer;
use super::sampler::create_indices;
use crate::config::{ActionRepr, ChunkConfig, NormalizeConfig};
use crate::episode::DatasetSpec;
use crate::stats::VectorStats;
use crate::{Error, Result};

/// One vector feature's place in the stacked observation.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObsPart {
    /// Feature name.
    pub name: String,
    /// Its width.
    pub dim: usize,
    /// Its first index in the observation vector.
    pub offset: usize,
}

/// Everything needed to cut, and to undo, the chunks of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkSpec {
    /// To.
    pub obs_horizon: usize,
    /// Tp.
    pub pred_horizon: usize,
    /// Ta.
    pub action_horizon: usize,
    /// Window rows padded before the episode start (To - 1).
    pub pad_before: usize,
    /// Window rows padded after the episode end (Ta - 1).
    pub pad_after: usize,
    /// The features stacked into one observation vector, in order.
    pub obs_features: Vec<ObsPart>,
    /// Width of one observation row.
    pub obs_dim: usize,
    /// Image features, referenced per observation row by global frame index.
    pub image_features: Vec<String>,
    /// The action feature.
    pub action_feature: String,
    /// The state feature relative and delta actions are taken against (one of `obs_features`).
    pub state_feature: String,
    /// Offset of the state feature in an observation row.
    pub state_offset: usize,
    /// The action representation.
    pub codec: ActionCodec,
}

impl ChunkSpec {
    /// Resolves the chunk config against the features a dataset has.
    pub fn resolve(config: &ChunkConfig, spec: &DatasetSpec) -> Result<ChunkSpec> {
        let names: Vec<String> = match &config.obs_features {
            Some(names) => names.clone(),
            None => {
                let mut names: Vec<String> = spec
                    .features
                    .iter()
                    .filter(|f| f.name.starts_with("observation.") && f.vector_dim().is_some())
                    .map(|f| f.name.clone())
                    .collect();
                names.sort();
                names
            }
        };
        if names.is_empty() {
            return Err(Error::config(
                "chunks.obs_features",
                "no observation vector feature: map one (for example `[features.\"observation.state\"]`) or list them",
            ));
        }
        let vector_dim = |name: &str, key: &str| -> Result<usize> {
            let feature = spec
                .features
                .iter()
                .find(|f| f.name == name)
                .ok_or_else(|| {
                    let known: Vec<&str> = spec.features.iter().map(|f| f.name.as_str()).collect();
                    Error::config(
                        key,
                        format!("feature `{name}` does not exist; the dataset has {known:?}"),
                    )
                })?;
            feature.vector_dim().ok_or_else(|| {
                Error::config(key, format!("feature `{name}` is an image, not a vector"))
            })
        };
        let mut obs_features = Vec::new();
        let mut offset = 0;
        for name in &names {
            let dim = vector_dim(name, "chunks.obs_features")?;
            obs_features.push(ObsPart {
                name: name.clone(),
                dim,
                offset,
            });
            offset += dim;
        }
        let action_dim = vector_dim(&config.action_feature, "chunks.action_feature")?;
        let state = obs_features.iter().find(|p| p.name == config.relative_to);
        let (state_offset, state_dim) = match (state, config.action) {
            (Some(p), _) => (p.offset, p.dim),
            (None, ActionRepr::Absolute) => (0, 0),
            (None, _) => {
                return Err(Error::config(
                    "chunks.relative_to",
                    format!(
                        "`{}` is not one of the observation features {names:?}",
                        config.relative_to
                    ),
                ))
            }
        };
        let (action_dims, state_dims) = if config.action == ActionRepr::Absolute {
            (Vec::new(), Vec::new())
        } else {
            let action_dims = config
                .action_dims
                .clone()
                .unwrap_or_else(|| (0..action_dim).collect());
            let state_dims = config
                .state_dims
                .clone()
                .unwrap_or_else(|| action_dims.clone());
            if let Some(bad) = action_dims.iter().find(|d| **d >= action_dim) {
                return Err(Error::config(
                    "chunks.action_dims",
                    format!(
                        "dim {bad} is out of range: `{}` has {action_dim} dims",
                        config.action_feature
                    ),
                ));
            }
            if let Some(bad) = state_dims.iter().find(|d| **d >= state_dim) {
                return Err(Error::config(
                    "chunks.state_dims",
                    format!("dim {bad} is out of range: `{}` has {state_dim} dims; set chunks.state_dims to the state dims the actions command", config.relative_to),
                ));
            }
            if action_dims.len() != state_dims.len() {
                return Err(Error::config(
                    "chunks.state_dims",
                    "give one state dim per relative action dim",
                ));
            }
            (action_dims, state_dims)
        };
        let image_features = spec
            .features
            .iter()
            .filter(|f| f.vector_dim().is_none())
            .map(|f| f.name.clone())
            .collect();
        Ok(ChunkSpec {
            obs_horizon: config.obs_horizon,
            pred_horizon: config.pred_horizon,
            action_horizon: config.action_horizon,
            pad_before: config.obs_horizon - 1,
            pad_after: config.action_horizon - 1,
            obs_features,
            obs_dim: offset,
            image_features,
            action_feature: config.action_feature.clone(),
            state_feature: config.relative_to.clone(),
            state_offset,
            codec: ActionCodec {
                representation: config.action,
                action_dim,
                action_dims,
                state_dims,
            },
        })
    }

    /// The current state (unnormalized) in a stacked observation of `obs_horizon` rows.
    pub fn current_state<'a>(&self, obs: &'a [f64]) -> &'a [f64] {
        &obs[(self.obs_horizon - 1) * self.obs_dim + self.state_offset..]
    }
}

/// The vectors of one episode that chunking needs.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeVectors {
    /// The episode index in the dataset.
    pub episode_index: i64,
    /// Global frame index of its first frame.
    pub from_index: i64,
    /// Number of frames.
    pub length: usize,
    /// Stacked observation rows, `length * obs_dim`.
    pub obs: Vec<f32>,
    /// Absolute action rows, `length * action_dim`.
    pub action: Vec<f32>,
}

/// Column-major chunk rows, one entry (or fixed-size group) per training sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChunkRows {
    /// Episode of each row.
    pub episode_index: Vec<i64>,
    /// Frame index (within the episode) of the current observation.
    pub frame_index: Vec<i64>,
    /// Global frame index of the current observation.
    pub index: Vec<i64>,
    /// Normalized stacked observations, `To * obs_dim` per row.
    pub obs: Vec<f32>,
    /// Normalized encoded actions, `Tp * action_dim` per row.
    pub action: Vec<f32>,
    /// Padding flags of the `To` observation rows.
    pub obs_is_pad: Vec<bool>,
    /// Padding flags of the `Tp` action rows.
    pub action_is_pad: Vec<bool>,
    /// Global frame index of each of the `To` observation rows (for images).
    pub obs_index: Vec<i64>,
    /// Sampling weight of each row (mode balancing), empty when every row weighs the same.
    pub weight: Vec<f32>,
}

impl ChunkRows {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.episode_index.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.episode_index.is_empty()
    }
}

/// Statistics of the values the model sees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkStats {
    /// Over every observation row of every chunk.
    pub obs: VectorStats,
    /// Over every encoded action row of every chunk (padding included).
    pub action: VectorStats,
}

/// The fitted normalizers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkNormalizers {
    /// For observation rows.
    pub obs: Normalizer,
    /// For encoded action rows.
    pub action: Normalizer,
}

/// What a chunk table holds, besides its rows: spec, stats, normalizers and counts.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkSummary {
    /// How the rows were cut.
    pub spec: ChunkSpec,
    /// Stats of the unnormalized encoded values.
    pub stats: ChunkStats,
    /// The normalizers fitted on them.
    pub normalizers: ChunkNormalizers,
    /// Number of rows.
    pub rows: usize,
    /// Whether the rows carry a sampling `weight`.
    pub weighted: bool,
    /// The table's file names in the folder it was written to, in row order.
    pub files: Vec<String>,
}

impl ChunkStats {
    /// Empty statistics for rows cut by `spec`.
    pub fn new(spec: &ChunkSpec) -> ChunkStats {
        ChunkStats {
            obs: VectorStats::new(spec.obs_dim),
            action: VectorStats::new(spec.codec.action_dim),
        }
    }

    /// Merges another part's statistics into these.
    pub fn merge(&mut self, other: &ChunkStats) {
        self.obs.merge(&other.obs);
        self.action.merge(&other.action);
    }
}

impl ChunkNormalizers {
    /// The normalizers of `normalize` fitted on `stats`.
    pub fn fit(normalize: NormalizeConfig, stats: &ChunkStats) -> ChunkNormalizers {
        ChunkNormalizers {
            obs: Normalizer::fit(normalize.obs, &stats.obs),
            action: Normalizer::fit(normalize.action, &stats.action),
        }
    }
}

/// Unnormalized rows of one episode (f64 so the representation and normalization lose nothing).
pub(crate) struct RawChunks {
    meta: ChunkRows,
    obs: Vec<f64>,
    action: Vec<f64>,
    /// Their statistics.
    pub(crate) stats: ChunkStats,
}

/// Cuts one episode into its windows, encodes their actions and measures them.
pub(crate) fn cut_episode(spec: &ChunkSpec, episode: &EpisodeVectors) -> RawChunks {
    let (to, tp, d_obs, d_act) = (
        spec.obs_horizon,
        spec.pred_horizon,
        spec.obs_dim,
        spec.codec.action_dim,
    );
    let windows = create_indices(&[episode.length], tp, spec.pad_before, spec.pad_after);
    let mut raw = RawChunks {
        meta: ChunkRows::default(),
        obs: Vec::with_capacity(windows.len() * to * d_obs),
        action: Vec::with_capacity(windows.len() * tp * d_act),
        stats: ChunkStats::new(spec),
    };
    let mut actions = Vec::with_capacity(tp * d_act);
    for window in &windows {
        let rows: Vec<(usize, bool)> = window.rows(tp).collect();
        let obs_start = raw.obs.len();
        for &(frame, pad) in &rows[..to] {
            raw.obs.extend(
                episode.obs[frame * d_obs..(frame + 1) * d_obs]
                    .iter()
                    .map(|v| f64::from(*v)),
            );
            raw.meta.obs_is_pad.push(pad);
            raw.meta.obs_index.push(episode.from_index + frame as i64);
        }
        actions.clear();
        for &(frame, pad) in &rows {
            actions.extend(
                episode.action[frame * d_act..(frame + 1) * d_act]
                    .iter()
                    .map(|v| f64::from(*v)),
            );
            raw.meta.action_is_pad.push(pad);
        }
        let current = rows[to - 1].0;
        let encoded = spec
            .codec
            .encode(&actions, spec.current_state(&raw.obs[obs_start..]));
        raw.action.extend(encoded);
        raw.meta.episode_index.push(episode.episode_index);
        raw.meta.frame_index.push(current as i64);
        raw.meta.index.push(episode.from_index + current as i64);
    }
    for row in raw.obs.chunks_exact(d_obs.max(1)) {
        for (s, x) in raw.stats.obs.dims.iter_mut().zip(row) {
            s.push(*x);
        }
    }
    for row in raw.action.chunks_exact(d_act.max(1)) {
        for (s, x) in raw.stats.action.dims.iter_mut().zip(row) {
            s.push(*x);
        }
    }
    raw
}

impl RawChunks {
    /// The rows, normalized by `normalizers` (each row's `weight` is left empty).
    pub(crate) fn normalized(self, normalizers: &ChunkNormalizers) -> ChunkRows {
        let mut rows = self.meta;
        rows.obs = normalizers
            .obs
            .normalize(&self.obs)
            .into_iter()
            .map(|v| v as f32)
            .collect();
        rows.action = normalizers
            .action
            .normalize(&self.action)
            .into_iter()
            .map(|v| v as f32)
            .collect();
        rows
    }
}

/// Turns one normalized chunk row back into absolute actions: unnormalize the observation to find the
/// current state, unnormalize the actions, undo the representation.
pub fn absolute_actions(
    spec: &ChunkSpec,
    normalizers: &ChunkNormalizers,
    obs: &[f32],
    action: &[f32],
) -> Vec<f64> {
    let obs: Vec<f64> = obs.iter().map(|v| f64::from(*v)).collect();
    let action: Vec<f64> = action.iter().map(|v| f64::from(*v)).collect();
    let obs = normalizers.obs.unnormalize(&obs);
    let encoded = normalizers.action.unnormalize(&action);
    spec.codec.to_absolute(&encoded, spec.current_state(&obs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chunk::stream::ChunkWriter;
    use crate::chunk::table::read_chunk_rows;
    use crate::episode::FeatureSpec;

    fn dataset_spec() -> DatasetSpec {
        DatasetSpec::new(
            10,
            vec![
                FeatureSpec::vector("observation.state", 3, None),
                FeatureSpec::vector("action", 2, None),
            ],
        )
    }

    fn episode(length: usize, from_index: i64) -> EpisodeVectors {
        let obs = (0..length * 3).map(|i| (i as f32) * 0.5).collect();
        let action = (0..length * 2).map(|i| 100.0 + i as f32).collect();
        EpisodeVectors {
            episode_index: from_index,
            from_index,
            length,
            obs,
            action,
        }
    }

    #[test]
    fn relative_chunks_invert_to_the_source_actions() {
        let config = ChunkConfig {
            state_dims: Some(vec![1, 2]),
            ..ChunkConfig::default()
        };
        let spec = ChunkSpec::resolve(&config, &dataset_spec()).expect("spec");
        let mut episodes = [episode(30, 0), episode(12, 30)];
        episodes[1].episode_index = 1;
        // Through the writer a dataset uses: spilled, then cut and normalized in a second pass.
        let dir = tempfile::tempdir().expect("tempdir");
        let mut writer = ChunkWriter::create(
            spec,
            NormalizeConfig::default(),
            &dir.path().join("episodes.spill"),
        )
        .expect("writer");
        writer.push(&episodes).expect("push");
        let set = writer.finish(dir.path(), None).expect("finish");
        assert!(!dir.path().join("episodes.spill").exists());
        assert_eq!(set.files, ["file-000.parquet"]);
        let table = dir.path().join(&set.files[0]);
        let rows = read_chunk_rows(&table).expect("rows");
        assert_eq!(set.rows, (30 - 7) + (12 - 7));
        assert_eq!(rows.len(), set.rows);
        let (to, tp) = (2, 16);
        for r in 0..rows.len() {
            let obs = &rows.obs[r * to * 3..(r + 1) * to * 3];
            let act = &rows.action[r * tp * 2..(r + 1) * tp * 2];
            assert!(act.iter().all(|v| (-1.0..=1.0).contains(v)));
            let absolute = absolute_actions(&set.spec, &set.normalizers, obs, act);
            let ep = &episodes[usize::from(rows.episode_index[r] != 0)];
            let current = rows.frame_index[r] as usize;
            for k in 0..tp {
                let frame = (current + k).saturating_sub(1).min(ep.length - 1);
                for d in 0..2 {
                    let expected = f64::from(ep.action[frame * 2 + d]);
                    assert!(
                        (absolute[k * 2 + d] - expected).abs() < 1e-4,
                        "row {r} step {k}"
                    );
                }
            }
        }
        // The first window pads one observation row and repeats frame 0.
        assert_eq!(&rows.obs_is_pad[..2], &[true, false]);
        assert_eq!(&rows.obs_index[..2], &[0, 0]);
    }

    #[test]
    fn missing_state_feature_is_a_config_error() {
        let config = ChunkConfig {
            relative_to: "observation.pose".into(),
            ..ChunkConfig::default()
        };
        let err = ChunkSpec::resolve(&config, &dataset_spec()).expect_err("no such state");
        assert!(err.to_string().contains("chunks.relative_to"), "{err}");
        let config = ChunkConfig {
            state_dims: Some(vec![0, 7]),
            ..ChunkConfig::default()
        };
        let err = ChunkSpec::resolve(&config, &dataset_spec()).expect_err("dim out of range");
        assert!(err.to_string().contains("chunks.state_dims"), "{err}");
    }
}
