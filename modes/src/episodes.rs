//! Behaviour modes of a dataset's episodes: each episode's path (some dims of one vector feature,
//! resampled to a fixed length) is labelled by k-means (k fixed or chosen by silhouette) or by a rule
//! (one dim's value at one frame), and the labels are saved as `dpdata/modes.parquet` (episode, mode,
//! distance to its mode's centre) beside `dpdata/modes.json` (the model: path, method, centres), so
//! new episodes are labelled by the same frozen model.

use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;

use arrow::array::{Array, AsArray, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Float64Type, Schema};
use serde::{Deserialize, Serialize};

use crate::kmeans::{centres, cluster, cluster_into, distance, nearest, normalized_entropy};
use dpdata_schemas::arrow_util::{
    column, read_parquet, to_i64_values, write_row_groups, Dictionary,
};
use dpdata_schemas::atomic::replace_file;
use dpdata_schemas::config::with_suggestion;
use dpdata_schemas::lerobot::info::write_json_pretty;
use dpdata_schemas::path_spec::{PathSpec, ResolvedPath};
use dpdata_schemas::{DatasetSpec, Episode, Error, Result};

/// The labels, relative to the dataset root.
pub const MODES_PARQUET: &str = "dpdata/modes.parquet";
/// The model, relative to the dataset root.
pub const MODES_JSON: &str = "dpdata/modes.json";
/// The `format` of `modes.json`.
pub const MODES_FORMAT: &str = "dpdata-modes/1";
/// Points each path is resampled to unless asked otherwise.
pub const DEFAULT_RESAMPLE: usize = 32;
/// The most modes `auto` looks for unless asked otherwise.
pub const DEFAULT_MAX_MODES: usize = 4;

/// How many modes k-means makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModeCount {
    /// The count in `2..=max` with the best mean silhouette, or one mode when none reaches
    /// [`crate::kmeans::MIN_SILHOUETTE`].
    Auto {
        /// The largest count tried.
        max: usize,
    },
    /// Exactly this many (fewer only with fewer episodes).
    Exactly(usize),
}

impl FromStr for ModeCount {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        match text.trim() {
            "auto" => Ok(ModeCount::Auto {
                max: DEFAULT_MAX_MODES,
            }),
            n => match n.parse::<usize>() {
                Ok(k) if k >= 1 => Ok(ModeCount::Exactly(k)),
                _ => Err(format!(
                    "`{text}`: expected `auto` or a mode count (1, 2, ...)"
                )),
            },
        }
    }
}

/// The frame a rule reads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RuleFrame {
    /// With `nearest`: the frame where this dim of the rule's feature comes nearest to `nearest`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dim: Option<usize>,
    /// The value `dim` is compared with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nearest: Option<f64>,
    /// Instead: the frame at this fraction of the episode (0 the first, 1 the last).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fraction: Option<f64>,
}

/// A labelling rule (a TOML file): the value of `dim` of `feature` at the frame `at` picks the mode;
/// mode `i` holds the values with exactly `i` thresholds at or below them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeRule {
    /// A vector feature.
    pub feature: String,
    /// The dim whose value decides.
    pub dim: usize,
    /// The frame that decides.
    pub at: RuleFrame,
    /// Ascending cut points: `thresholds.len() + 1` modes.
    pub thresholds: Vec<f64>,
    /// A name per mode (default: the mode numbers).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub names: Vec<String>,
}

impl ModeRule {
    /// Reads and checks a rule file; errors name the file and the key.
    pub fn read(path: &Path) -> Result<ModeRule> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let rule: ModeRule = toml::from_str(&text).map_err(|e| {
            let message = e.message().to_string();
            Error::format(path, with_suggestion(&message))
        })?;
        rule.check()
            .map_err(|message| Error::format(path, message))?;
        Ok(rule)
    }

    fn check(&self) -> std::result::Result<(), String> {
        if self.thresholds.is_empty() {
            return Err("`thresholds` is empty: give at least one cut point".into());
        }
        if self.thresholds.windows(2).any(|w| w[0] >= w[1])
            || self.thresholds.iter().any(|t| !t.is_finite())
        {
            return Err(format!(
                "`thresholds` {:?} must be finite and strictly ascending",
                self.thresholds
            ));
        }
        if !self.names.is_empty() && self.names.len() != self.thresholds.len() + 1 {
            return Err(format!(
                "`names` has {} names for {} modes (one more than the thresholds)",
                self.names.len(),
                self.thresholds.len() + 1
            ));
        }
        match (&self.at.dim, &self.at.nearest, &self.at.fraction) {
            (Some(_), Some(v), None) if v.is_finite() => Ok(()),
            (None, None, Some(f)) if (0.0..=1.0).contains(f) => Ok(()),
            _ => Err(
                "`at` takes `{ dim = D, nearest = V }` (the frame where dim D is nearest V) or `{ fraction = F }` with F in [0, 1]"
                    .into(),
            ),
        }
    }

    /// Number of modes.
    pub fn count(&self) -> usize {
        self.thresholds.len() + 1
    }

    /// The mode of an episode whose `feature` rows (`width` values each) are `values`.
    fn label(&self, values: &[f32], width: usize) -> usize {
        let rows: Vec<&[f32]> = values.chunks_exact(width).collect();
        let frame = match (self.at.dim, self.at.nearest, self.at.fraction) {
            (Some(d), Some(v), _) => rows
                .iter()
                .enumerate()
                .min_by(|a, b| {
                    (f64::from(a.1[d]) - v)
                        .abs()
                        .total_cmp(&(f64::from(b.1[d]) - v).abs())
                })
                .map_or(0, |(i, _)| i),
            (_, _, Some(f)) => (f * rows.len().saturating_sub(1) as f64).round() as usize,
            _ => 0,
        };
        let value = rows.get(frame).map_or(f64::NAN, |r| f64::from(r[self.dim]));
        self.thresholds.iter().filter(|t| value >= **t).count()
    }
}

/// How modes are found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ModeMethod {
    /// k-means over the resampled paths (k-means++ seeding, restarts, seeded).
    KMeans {
        /// How many modes.
        count: ModeCount,
        /// The seed of the initialization.
        seed: u64,
    },
    /// A rule.
    Rule(ModeRule),
}

/// A fitted labelling: new episodes get the mode of the nearest centre (k-means) or of the rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModeModel {
    /// Always [`MODES_FORMAT`].
    pub format: String,
    /// The path each episode is reduced to.
    pub path: PathSpec,
    /// Points the path is resampled to.
    pub resample: usize,
    /// How the modes were found.
    pub method: ModeMethod,
    /// Mean silhouette of the fitted labelling (0 for one mode).
    pub silhouette: f64,
    /// A name per mode.
    pub names: Vec<String>,
    /// Each mode's mean resampled path (empty for a mode no episode has).
    pub centres: Vec<Vec<f64>>,
}

/// One episode's mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EpisodeMode {
    /// The episode index.
    pub episode: usize,
    /// Its mode.
    pub mode: usize,
    /// Distance of its resampled path from its mode's centre (`None` when the mode has none).
    pub distance: Option<f64>,
}

/// The modes of a dataset's episodes and the model that labelled them.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeModes {
    /// The model.
    pub model: ModeModel,
    /// One entry per episode, in episode order.
    pub episodes: Vec<EpisodeMode>,
}

/// An episode's path, resolved against a dataset.
struct PathReader {
    resolved: ResolvedPath,
    resample: usize,
}

impl PathReader {
    fn new(path: &PathSpec, resample: usize, spec: &DatasetSpec) -> Result<PathReader> {
        if resample < 2 {
            return Err(Error::invalid(
                format!("modes of `{path}`"),
                format!("resample to at least 2 points, not {resample}"),
            ));
        }
        Ok(PathReader {
            resolved: path.resolve(spec, "the dataset")?,
            resample,
        })
    }

    fn read(&self, index: usize, episode: &Episode) -> Result<Vec<f64>> {
        let points = self.resolved.points(episode);
        if points.is_empty() {
            return Err(Error::invalid(
                format!("episode {index}"),
                format!("has no frames of `{}`", self.resolved.spec.feature),
            ));
        }
        Ok(crate::kmeans::resample(&points, self.resample))
    }
}

fn rule_values<'a>(
    rule: &ModeRule,
    spec: &DatasetSpec,
    episode: &'a Episode,
) -> Result<(&'a [f32], usize)> {
    let context = format!("mode rule on `{}`", rule.feature);
    let index = spec.feature_index(&rule.feature).ok_or_else(|| {
        Error::invalid(
            &context,
            format!("the dataset has no feature `{}`", rule.feature),
        )
    })?;
    let width = spec.features[index]
        .vector_dim()
        .ok_or_else(|| Error::invalid(&context, "is an image feature, not a vector"))?;
    let dims = [Some(rule.dim), rule.at.dim];
    if let Some(d) = dims.iter().flatten().find(|d| **d >= width) {
        return Err(Error::invalid(
            &context,
            format!(
                "dim {d} is out of range: `{}` has {width} dims",
                rule.feature
            ),
        ));
    }
    let values = episode
        .vector(index)
        .ok_or_else(|| Error::invalid(&context, "the episode has no such column"))?;
    Ok((values, width))
}

impl ModeModel {
    /// Fits a labelling on `episodes` (in episode order) and labels them.
    pub fn fit(
        spec: &DatasetSpec,
        episodes: &[&Episode],
        path: &PathSpec,
        resample: usize,
        method: ModeMethod,
    ) -> Result<EpisodeModes> {
        let reader = PathReader::new(path, resample, spec)?;
        let paths = episodes
            .iter()
            .enumerate()
            .map(|(i, e)| reader.read(i, e))
            .collect::<Result<Vec<_>>>()?;
        let (labels, count, silhouette, names) = match &method {
            ModeMethod::KMeans { count, seed } => {
                let modes = match count {
                    ModeCount::Auto { max } => cluster(&paths, *max, *seed),
                    ModeCount::Exactly(k) => cluster_into(&paths, *k, *seed),
                };
                let names = (0..modes.count).map(|m| m.to_string()).collect();
                (modes.labels, modes.count, modes.silhouette, names)
            }
            ModeMethod::Rule(rule) => {
                let labels = episodes
                    .iter()
                    .map(|e| rule_values(rule, spec, e).map(|(v, w)| rule.label(v, w)))
                    .collect::<Result<Vec<_>>>()?;
                let names = if rule.names.is_empty() {
                    (0..rule.count()).map(|m| m.to_string()).collect()
                } else {
                    rule.names.clone()
                };
                (labels, rule.count(), 0.0, names)
            }
        };
        let model = ModeModel {
            format: MODES_FORMAT.into(),
            path: path.clone(),
            resample,
            method,
            silhouette,
            names,
            centres: centres(&paths, &labels, count),
        };
        let episodes = paths
            .iter()
            .zip(&labels)
            .enumerate()
            .map(|(episode, (p, mode))| EpisodeMode {
                episode,
                mode: *mode,
                distance: model.distance_to(*mode, p),
            })
            .collect();
        Ok(EpisodeModes { model, episodes })
    }

    fn distance_to(&self, mode: usize, path: &[f64]) -> Option<f64> {
        self.centres
            .get(mode)
            .filter(|c| c.len() == path.len())
            .map(|c| distance(c, path))
    }

    /// Number of modes.
    pub fn count(&self) -> usize {
        self.names.len()
    }

    /// Every episode's mode by the frozen model (in order, as episodes `0..`).
    pub fn label_all(&self, spec: &DatasetSpec, episodes: &[&Episode]) -> Result<EpisodeModes> {
        let episodes = episodes
            .iter()
            .enumerate()
            .map(|(episode, e)| {
                self.label(spec, e).map(|(mode, distance)| EpisodeMode {
                    episode,
                    mode,
                    distance,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(EpisodeModes {
            model: self.clone(),
            episodes,
        })
    }

    /// The mode of a new episode by the frozen model, with its distance from that mode's centre.
    pub fn label(&self, spec: &DatasetSpec, episode: &Episode) -> Result<(usize, Option<f64>)> {
        let path = PathReader::new(&self.path, self.resample, spec)?.read(0, episode)?;
        let mode = match &self.method {
            ModeMethod::KMeans { .. } => nearest(&path, &self.centres).map_or(0, |(m, _)| m),
            ModeMethod::Rule(rule) => {
                let (values, width) = rule_values(rule, spec, episode)?;
                rule.label(values, width)
            }
        };
        Ok((mode, self.distance_to(mode, &path)))
    }
}

/// Shares of `labels` over `count` modes.
pub fn shares_of(labels: impl IntoIterator<Item = usize>, count: usize) -> Vec<f64> {
    let mut counts = vec![0usize; count];
    let mut total = 0usize;
    for label in labels {
        if let Some(c) = counts.get_mut(label) {
            *c += 1;
        }
        total += 1;
    }
    counts
        .iter()
        .map(|c| {
            if total == 0 {
                0.0
            } else {
                *c as f64 / total as f64
            }
        })
        .collect()
}

impl EpisodeModes {
    /// The mode of each episode, in order.
    pub fn labels(&self) -> Vec<usize> {
        self.episodes.iter().map(|e| e.mode).collect()
    }

    /// The share of the episodes in each mode (every mode of the model, empty ones too).
    pub fn shares(&self) -> Vec<f64> {
        shares_of(self.labels(), self.model.count())
    }

    /// `H / log K` of the shares.
    pub fn entropy(&self) -> f64 {
        normalized_entropy(&self.shares())
    }

    /// Writes `dpdata/modes.parquet` and `dpdata/modes.json` under `root` (each replaced whole).
    pub fn write(&self, root: &Path) -> Result<()> {
        let schema = Arc::new(Schema::new(vec![
            Field::new("episode_index", DataType::Int64, false),
            Field::new("mode", DataType::Int64, false),
            Field::new("mode_name", DataType::Utf8, false),
            Field::new("distance", DataType::Float64, true),
        ]));
        let name = |m: usize| {
            self.model
                .names
                .get(m)
                .cloned()
                .unwrap_or_else(|| m.to_string())
        };
        let parquet = root.join(MODES_PARQUET);
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(Int64Array::from_iter_values(
                    self.episodes.iter().map(|e| e.episode as i64),
                )),
                Arc::new(Int64Array::from_iter_values(
                    self.episodes.iter().map(|e| e.mode as i64),
                )),
                Arc::new(StringArray::from_iter_values(
                    self.episodes.iter().map(|e| name(e.mode)),
                )),
                Arc::new(Float64Array::from_iter(
                    self.episodes.iter().map(|e| e.distance),
                )),
            ],
        )
        .map_err(|e| Error::arrow(&parquet, e))?;
        replace_file(&parquet, |tmp| {
            write_row_groups(Dictionary::Off, tmp, schema, [batch])
        })?;
        let json = root.join(MODES_JSON);
        let value = serde_json::to_value(&self.model).map_err(|e| Error::json(&json, e))?;
        replace_file(&json, |tmp| write_json_pretty(tmp, &value))
    }

    /// Reads the modes saved under `root`, `None` when there are none.
    pub fn read(root: &Path) -> Result<Option<EpisodeModes>> {
        let (json, parquet) = (root.join(MODES_JSON), root.join(MODES_PARQUET));
        if !json.is_file() {
            return Ok(None);
        }
        let text = std::fs::read(&json).map_err(|e| Error::io(&json, e))?;
        let model: ModeModel = serde_json::from_slice(&text).map_err(|e| Error::json(&json, e))?;
        if model.format != MODES_FORMAT {
            return Err(Error::format(
                &json,
                format!("format `{}` is not `{MODES_FORMAT}`", model.format),
            ));
        }
        let (_, batches) = read_parquet(&parquet)?;
        let mut episodes = Vec::new();
        for batch in &batches {
            let index = to_i64_values(
                column(batch, "episode_index", &parquet)?,
                "episode_index",
                &parquet,
            )?;
            let mode = to_i64_values(column(batch, "mode", &parquet)?, "mode", &parquet)?;
            let distance = column(batch, "distance", &parquet)?;
            let distance = distance
                .as_primitive_opt::<Float64Type>()
                .ok_or_else(|| Error::format(&parquet, "column `distance` is not float64"))?;
            for (row, (e, m)) in index.iter().zip(&mode).enumerate() {
                let (Ok(episode), Ok(mode)) = (usize::try_from(*e), usize::try_from(*m)) else {
                    return Err(Error::format(
                        &parquet,
                        format!("row {row}: negative episode or mode"),
                    ));
                };
                if mode >= model.count() {
                    return Err(Error::format(
                        &parquet,
                        format!(
                            "row {row}: mode {mode}, but {MODES_JSON} has {} modes",
                            model.count()
                        ),
                    ));
                }
                episodes.push(EpisodeMode {
                    episode,
                    mode,
                    distance: distance.is_valid(row).then(|| distance.value(row)),
                });
            }
        }
        Ok(Some(EpisodeModes { model, episodes }))
    }

    /// The mode of episode `index`, if it was labelled.
    pub fn mode_of(&self, index: usize) -> Option<usize> {
        self.episodes
            .iter()
            .find(|e| e.episode == index)
            .map(|e| e.mode)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpdata_schemas::{Column, EpisodeOrigin, FeatureSpec};
    use dpdata_tasks::sample_task::SampleTask;

    fn spec() -> DatasetSpec {
        DatasetSpec::new(10, vec![FeatureSpec::vector("observation.state", 2, None)])
    }

    fn episode(states: &[[f32; 2]]) -> Episode {
        Episode {
            task: "t".into(),
            length: states.len(),
            columns: vec![Column::Vector(states.iter().flatten().copied().collect())],
            origin: EpisodeOrigin {
                input: 0,
                source_episode: 0,
                from_frame: 0,
                to_frame: states.len(),
            },
        }
    }

    fn sample_rule() -> ModeRule {
        ModeRule {
            feature: "observation.state".into(),
            dim: 0,
            at: RuleFrame {
                dim: Some(1),
                nearest: Some(0.5),
                fraction: None,
            },
            thresholds: vec![0.5],
            names: vec!["left".into(), "right".into()],
        }
    }

    #[test]
    fn kmeans_and_the_rule_agree_with_the_task_and_round_trip() {
        let task = SampleTask::default();
        let demos = task.demos_with_share(20, 1, 0.8);
        let episodes: Vec<Episode> = demos.iter().map(|d| episode(&d.states)).collect();
        let refs: Vec<&Episode> = episodes.iter().collect();
        let truth: Vec<usize> = demos
            .iter()
            .map(|d| usize::from(d.mode == dpdata_tasks::sample_task::Mode::Right))
            .collect();
        let path: PathSpec = "observation.state:0,1".parse().expect("path");
        let by_rule = ModeModel::fit(&spec(), &refs, &path, 32, ModeMethod::Rule(sample_rule()))
            .expect("rule");
        assert_eq!(by_rule.labels(), truth);
        assert_eq!(by_rule.shares(), vec![0.8, 0.2]);
        let kmeans = ModeMethod::KMeans {
            count: ModeCount::Auto { max: 4 },
            seed: 0,
        };
        let by_kmeans = ModeModel::fit(&spec(), &refs, &path, 32, kmeans).expect("kmeans");
        assert_eq!(by_kmeans.labels(), truth, "left is the larger mode, 0");
        assert!(by_kmeans.model.silhouette > 0.5);
        assert!(by_kmeans
            .episodes
            .iter()
            .all(|e| e.distance.is_some_and(|d| d < 0.5)));
        let (mode, _) = by_kmeans.model.label(&spec(), &episodes[4]).expect("label");
        assert_eq!(mode, truth[4]);

        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::create_dir(dir.path().join("dpdata")).expect("mkdir");
        assert_eq!(EpisodeModes::read(dir.path()).expect("none"), None);
        by_rule.write(dir.path()).expect("write");
        let back = EpisodeModes::read(dir.path()).expect("read").expect("some");
        assert_eq!(back, by_rule);
    }

    #[test]
    fn bad_rules_name_the_key() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("rule.toml");
        let check = |text: &str| {
            std::fs::write(&file, text).expect("write");
            ModeRule::read(&file).expect_err("bad").to_string()
        };
        let err = check("feature = \"s\"\ndim = 0\nthreshold = [0.5]\nat = { fraction = 0.5 }\n");
        assert!(err.contains("thresholds"), "{err}");
        let err =
            check("feature = \"s\"\ndim = 0\nthresholds = [0.5, 0.1]\nat = { fraction = 0.5 }\n");
        assert!(err.contains("strictly ascending"), "{err}");
        let err = check("feature = \"s\"\ndim = 0\nthresholds = [0.5]\nat = { dim = 1 }\n");
        assert!(err.contains("`at` takes"), "{err}");
        assert!(err.contains("rule.toml"), "{err}");
        assert_eq!("auto".parse(), Ok(ModeCount::Auto { max: 4 }));
        assert_eq!("3".parse(), Ok(ModeCount::Exactly(3)));
        assert!("0".parse::<ModeCount>().is_err());
    }
}
