//! `dpdata.toml`: which source arrays become which features, and how chunks are cut and normalized.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::feature_config::deserialize_features;
pub use crate::feature_config::{ArraySlice, Derived, FeatureConfig, FeatureSource, TopicFields};
use crate::limits::{check_range, MAX_FPS, MAX_HORIZON, MAX_VIDEO_FILE_MB};
use crate::log_config::check_seconds;
pub use crate::log_config::{
    Clock, EpisodeConfig, EpisodeSplit, GridPhase, OnStale, SyncConfig, SyncMethod,
};
use crate::{Error, Result};
use dpdata_media::video::VideoSettings;

/// The whole configuration of an ingest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Output frame rate. Sources with a rate of their own (LeRobot) use theirs when unset; zarr needs it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<u32>,
    /// Task string for episodes whose source has none (zarr).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    /// `robot_type` written to `meta/info.json`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_type: Option<String>,
    /// LeRobot video inputs: how far (seconds) a decoded frame may lie from `from_timestamp +
    /// timestamp` (LeRobot's `tolerance_s`; 1e-4 when unset).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub video_tolerance_s: Option<f64>,
    /// Output features by name (`observation.state`, `action`, `observation.image`, ...). Empty means
    /// every feature of a LeRobot source passes through unchanged.
    #[serde(default, deserialize_with = "deserialize_features")]
    pub features: BTreeMap<String, FeatureConfig>,
    /// Logs: how topics are sampled onto the frame grid.
    #[serde(default)]
    pub sync: SyncConfig,
    /// Logs: how a log is cut into episodes.
    #[serde(default)]
    pub episodes: EpisodeConfig,
    /// How training chunks are cut, represented and normalized.
    #[serde(default)]
    pub chunks: ChunkConfig,
    /// How the dataset stores its camera features.
    #[serde(default, skip_serializing_if = "OutputConfig::is_default")]
    pub output: OutputConfig,
}

/// How a dataset stores its camera features (`[output]`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct OutputConfig {
    /// `png` (every frame in the data parquet, as each camera's `image_format` says: PNG unless
    /// set) or `video` (LeRobot's mp4 files).
    pub images: ImageStorage,
    /// The encoder settings when `images = "video"`.
    pub video: VideoSettings,
}

impl OutputConfig {
    /// Whether nothing differs from the defaults (then the config's bytes and hash are as before).
    pub fn is_default(&self) -> bool {
        *self == OutputConfig::default()
    }
}

/// How camera frames are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ImageStorage {
    /// An encoded frame per row in the data parquet (each camera's `image_format`; PNG, lossless
    /// and the same bytes on any machine, unless set).
    #[default]
    Png,
    /// LeRobot's `videos/<feature>/chunk-XXX/file-YYY.mp4`, several episodes per file.
    Video,
}

/// The action representation the model is trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ActionRepr {
    /// Actions as recorded.
    Absolute,
    /// Action dims minus the mapped state dims of the current frame.
    #[default]
    Relative,
    /// Row 0 relative to the current state, every later row minus the row before it.
    Delta,
}

/// A normalization mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum NormalizeMode {
    /// diffusion_policy `limits`: [min, max] to [-1, 1]; a range under 1e-4 maps to 0.
    #[default]
    MinMax,
    /// (x - mean) / std; a std under 1e-4 only centres.
    MeanStd,
    /// [q01, q99] to [-1, 1], not clipped.
    Quantile,
    /// Unchanged.
    Identity,
}

/// Normalization for observations and actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormalizeConfig {
    /// Mode for the stacked observation vector.
    pub obs: NormalizeMode,
    /// Mode for the action chunk.
    pub action: NormalizeMode,
}

impl Default for NormalizeConfig {
    fn default() -> Self {
        NormalizeConfig {
            obs: NormalizeMode::MinMax,
            action: NormalizeMode::MinMax,
        }
    }
}

/// `normalize = "min_max"` or `normalize = { obs = "...", action = "..." }`.
#[derive(Deserialize)]
#[serde(untagged)]
enum NormalizeInput {
    Both(NormalizeMode),
    Each(NormalizeConfig),
}

fn deserialize_normalize<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<NormalizeConfig, D::Error> {
    match NormalizeInput::deserialize(d) {
        Ok(NormalizeInput::Both(mode)) => Ok(NormalizeConfig { obs: mode, action: mode }),
        Ok(NormalizeInput::Each(each)) => Ok(each),
        Err(_) => Err(serde::de::Error::custom(
            "expected one of \"min_max\", \"mean_std\", \"quantile\", \"identity\", or { obs = \"...\", action = \"...\" }",
        )),
    }
}

/// How windows are cut (diffusion_policy's SequenceSampler) and what they hold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChunkConfig {
    /// To: stacked observations per sample.
    pub obs_horizon: usize,
    /// Tp: predicted actions per sample (the window length).
    pub pred_horizon: usize,
    /// Ta: actions executed per inference.
    pub action_horizon: usize,
    /// The feature holding actions.
    pub action_feature: String,
    /// The vector features stacked into `obs`, in order; unset = every `observation.*` vector feature by name.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub obs_features: Option<Vec<String>>,
    /// The action representation.
    pub action: ActionRepr,
    /// The state feature that relative and delta actions are taken against.
    pub relative_to: String,
    /// Which action dims are made relative; unset = all. The others stay absolute (a gripper, say).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub action_dims: Option<Vec<usize>>,
    /// For each relative action dim, the dim of `relative_to` it is taken against; unset = the same index.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub state_dims: Option<Vec<usize>>,
    /// Normalization of `obs` and `action`.
    #[serde(deserialize_with = "deserialize_normalize")]
    pub normalize: NormalizeConfig,
}

impl Default for ChunkConfig {
    fn default() -> Self {
        ChunkConfig {
            obs_horizon: 2,
            pred_horizon: 16,
            action_horizon: 8,
            action_feature: "action".into(),
            obs_features: None,
            action: ActionRepr::Relative,
            relative_to: "observation.state".into(),
            action_dims: None,
            state_dims: None,
            normalize: NormalizeConfig::default(),
        }
    }
}

impl Config {
    /// Whether a feature reads a log's camera topic (frames decoded and encoded by the megabyte).
    pub fn maps_log_cameras(&self) -> bool {
        self.features
            .values()
            .any(|feature| matches!(feature.source, FeatureSource::Camera { .. }))
    }

    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Config> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Config::parse(&text).map_err(|e| match e {
            Error::ConfigFile { message, .. } => Error::ConfigFile {
                path: path.to_path_buf(),
                message,
            },
            Error::Config { key, message } => Error::ConfigFile {
                path: path.to_path_buf(),
                message: format!("key `{key}`: {message}"),
            },
            other => other,
        })
    }

    /// Parses and validates config text.
    pub fn parse(text: &str) -> Result<Config> {
        let config: Config = toml::from_str(text).map_err(|e| Error::ConfigFile {
            path: "<config>".into(),
            message: with_suggestion(&e.to_string()),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks values that the types cannot: horizons, source definitions.
    pub fn validate(&self) -> Result<()> {
        let c = &self.chunks;
        for (key, value) in [
            ("chunks.obs_horizon", c.obs_horizon),
            ("chunks.pred_horizon", c.pred_horizon),
            ("chunks.action_horizon", c.action_horizon),
        ] {
            check_range(key, value, 1, MAX_HORIZON, "frames")?;
        }
        if c.pred_horizon + 1 < c.obs_horizon + c.action_horizon {
            return Err(Error::config(
                "chunks.pred_horizon",
                format!(
                    "must be at least obs_horizon + action_horizon - 1 = {} so the executed actions fit the window",
                    c.obs_horizon + c.action_horizon - 1
                ),
            ));
        }
        if let (Some(a), Some(s)) = (&c.action_dims, &c.state_dims) {
            if a.len() != s.len() {
                return Err(Error::config(
                    "chunks.state_dims",
                    format!("has {} entries but chunks.action_dims has {}: give one state dim per action dim", s.len(), a.len()),
                ));
            }
        }
        if let Some(fps) = self.fps {
            check_range("fps", fps, 1, MAX_FPS, "Hz")?;
        }
        check_range(
            "output.video.file_size_mb",
            self.output.video.file_size_mb,
            0,
            MAX_VIDEO_FILE_MB,
            "MiB",
        )?;
        for (name, feature) in &self.features {
            if name.trim().is_empty() {
                return Err(Error::config("features", "a feature name is empty"));
            }
            if let Some(seconds) = feature.max_staleness {
                check_seconds(&format!("features.\"{name}\".max_staleness"), seconds)?;
            }
            if self.output.images == ImageStorage::Video
                && feature.image_format != dpdata_media::images::FrameFormat::Png
            {
                return Err(Error::config(
                    format!("features.\"{name}\".image_format"),
                    "stores frames in the data files; with `[output] images = \"video\"` every camera is an mp4 (leave image_format out)",
                ));
            }
            if let FeatureSource::Derived {
                state: Some(state), ..
            } = &feature.source
            {
                if !self.features.contains_key(state) {
                    return Err(Error::config(
                        format!("features.\"{name}\".state"),
                        format!("no feature `{state}` is configured"),
                    ));
                }
            }
        }
        self.sync.validate()?;
        if let Some(reference) = &self.sync.reference {
            match self.features.get(reference) {
                Some(f) if !matches!(f.source, FeatureSource::Derived { .. }) => {}
                Some(_) => {
                    return Err(Error::config(
                        "sync.reference",
                        format!("`{reference}` is derived from another feature: name a feature read from a topic"),
                    ))
                }
                None => {
                    return Err(Error::config(
                        "sync.reference",
                        format!(
                            "no feature `{reference}` is configured (features: {:?})",
                            self.features.keys().collect::<Vec<_>>()
                        ),
                    ))
                }
            }
            if self.sync.phase != GridPhase::Start {
                return Err(Error::config(
                    "sync.phase",
                    "applies to the fixed grid; with sync.reference the frames are at the reference's messages",
                ));
            }
        }
        self.episodes.validate()
    }

    /// The config as TOML with every key present (defaults filled in); unset optional keys are comments.
    pub fn render(&self) -> String {
        let mut out =
            String::from("# dpdata.toml with every default filled in (dpdata config show)\n");
        if self.fps.is_none() {
            out.push_str("# fps = <unset: the source's own rate; required for zarr>\n");
        }
        if self.task.is_none() {
            out.push_str("# task = <unset: the source's tasks; zarr episodes get \"default\">\n");
        }
        if self.robot_type.is_none() {
            out.push_str("# robot_type = <unset: null>\n");
        }
        if self.features.is_empty() {
            out.push_str(
                "# [features.\"<name>\"] <none: a LeRobot source passes through every feature>\n",
            );
        }
        if self.chunks.obs_features.is_none() {
            out.push_str(
                "# chunks.obs_features = <unset: every observation.* vector feature, by name>\n",
            );
        }
        if self.chunks.action_dims.is_none() {
            out.push_str("# chunks.action_dims = <unset: every action dim>\n");
        }
        if self.chunks.state_dims.is_none() {
            out.push_str("# chunks.state_dims = <unset: the same indices as action_dims>\n");
        }
        if self.sync.max_staleness.is_none() {
            out.push_str("# sync.max_staleness = <unset: no limit (logs)>\n");
        }
        if self.sync.reference.is_none() {
            out.push_str("# sync.reference = <unset: a fixed grid at the fps (logs)>\n");
        }
        if self.sync.phase == GridPhase::Start {
            out.push_str(
                "# sync.phase = \"start\" <default: the grid starts at the latest first message>\n",
            );
        }
        if self.episodes.marker_topic.is_none() {
            out.push_str("# episodes.marker_topic = <unset: needed by split = \"marker\">\n");
        }
        if self.episodes.trim_idle.is_none() {
            out.push_str("# episodes.trim_idle = <unset: no trimming>\n");
        }
        if self.video_tolerance_s.is_none() {
            out.push_str("# video_tolerance_s = <unset: 1e-4 s (LeRobot video inputs)>\n");
        }
        if self.output.is_default() {
            let v = &self.output.video;
            out.push_str(&format!(
                "# [output] images = \"png\" <default; \"video\" writes LeRobot mp4 files with \
                 [output.video] codec = {:?}, pix_fmt = {:?}, g = {}, crf = {}, preset = {:?}, \
                 file_size_mb = {}>\n",
                v.codec,
                v.pix_fmt,
                v.g,
                v.crf,
                v.preset.as_deref().unwrap_or(""),
                v.file_size_mb
            ));
        }
        out.push('\n');
        out.push_str(
            &toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot render: {e}\n")),
        );
        out
    }

    /// A stable hash of the normalized config (sha256 of its canonical JSON).
    pub fn hash(&self) -> String {
        use sha2::Digest;
        let json = serde_json::to_vec(self).unwrap_or_default();
        hex(&sha2::Sha256::digest(json))
    }
}

/// Lower-case hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Adds "did you mean" to serde's unknown-field message (the closest expected key, when one is close).
pub fn with_suggestion(message: &str) -> String {
    let Some(start) = message.find("unknown field `") else {
        return message.to_string();
    };
    let rest = &message[start + "unknown field `".len()..];
    let Some(end) = rest.find('`') else {
        return message.to_string();
    };
    let unknown = &rest[..end];
    let expected: Vec<&str> = rest[end..].split('`').skip(2).step_by(2).collect();
    match expected
        .iter()
        .min_by_key(|candidate| edit_distance(unknown, candidate))
    {
        Some(best) if edit_distance(unknown, best) <= 3.max(unknown.len() / 3) => {
            format!("{}\ndid you mean `{best}`?", message.trim_end())
        }
        _ => message.to_string(),
    }
}

/// Levenshtein distance between two short strings.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut previous: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut current = vec![i + 1];
        for (j, cb) in b.iter().enumerate() {
            let substitution = previous[j] + usize::from(ca != *cb);
            current.push(substitution.min(previous[j + 1] + 1).min(current[j] + 1));
        }
        previous = current;
    }
    previous[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_follow_diffusion_policy() {
        let config = Config::parse("").expect("empty config");
        assert_eq!(config.chunks.obs_horizon, 2);
        assert_eq!(config.chunks.pred_horizon, 16);
        assert_eq!(config.chunks.action_horizon, 8);
        assert_eq!(config.chunks.action, ActionRepr::Relative);
        assert_eq!(config.chunks.normalize.action, NormalizeMode::MinMax);
    }

    #[test]
    fn unknown_key_is_named_with_a_suggestion() {
        let err = Config::parse("[chunks]\nobs_horizn = 3\n").expect_err("typo");
        let text = err.to_string();
        assert!(text.contains("obs_horizn"), "{text}");
        assert!(text.contains("did you mean `obs_horizon`?"), "{text}");
    }

    #[test]
    fn normalize_accepts_one_mode_or_a_table() {
        let one = Config::parse("[chunks]\nnormalize = \"quantile\"\n").expect("one mode");
        assert_eq!(
            one.chunks.normalize,
            NormalizeConfig {
                obs: NormalizeMode::Quantile,
                action: NormalizeMode::Quantile
            }
        );
        let each =
            Config::parse("[chunks]\nnormalize = { obs = \"identity\", action = \"mean_std\" }\n")
                .expect("table");
        assert_eq!(
            each.chunks.normalize,
            NormalizeConfig {
                obs: NormalizeMode::Identity,
                action: NormalizeMode::MeanStd
            }
        );
        assert!(Config::parse("[chunks]\nnormalize = \"minmax\"\n").is_err());
    }

    #[test]
    fn horizons_are_checked() {
        let err = Config::parse("[chunks]\npred_horizon = 4\n").expect_err("too short");
        assert!(err.to_string().contains("chunks.pred_horizon"), "{err}");
    }

    #[test]
    fn sources_and_array_are_exclusive() {
        let err = Config::parse("[features.a]\narray = \"x\"\nsources = [{ array = \"y\" }]\n")
            .expect_err("both");
        assert!(err.to_string().contains("features.\"a\""), "{err}");
        let ok = Config::parse(
            "[features.a]\nsources = [{ array = \"y\", dims = [1] }, { array = \"z\" }]\n",
        )
        .expect("sources");
        assert_eq!(ok.features["a"].source.arrays(), ["y", "z"]);
    }

    #[test]
    fn render_round_trips() {
        let config =
            Config::parse("fps = 10\n[features.action]\narray = \"action\"\n").expect("config");
        let rendered = config.render();
        assert!(rendered.contains("obs_horizon = 2"), "{rendered}");
        assert_eq!(Config::parse(&rendered).expect("rendered parses"), config);
    }

    #[test]
    fn the_sync_reference_names_a_feature_read_from_a_topic() {
        let features = "[features.state]\ntopic = \"/s\"\nfields = [\"x\"]\n[features.action]\nfrom = \"next_state\"\nstate = \"state\"\n";
        let ok = Config::parse(&format!("{features}[sync]\nreference = \"state\"\n")).expect("ok");
        assert_eq!(ok.sync.reference.as_deref(), Some("state"));
        assert_ne!(ok.hash(), Config::parse(features).expect("plain").hash());
        for (sync, key, says) in [
            (
                "reference = \"stat\"",
                "sync.reference",
                "no feature `stat`",
            ),
            ("reference = \"action\"", "sync.reference", "derived"),
            (
                "reference = \"state\"\nphase = \"least_stale\"",
                "sync.phase",
                "fixed grid",
            ),
            ("phase = \"late\"", "phase", "start"),
        ] {
            let err = Config::parse(&format!("{features}[sync]\n{sync}\n")).expect_err(sync);
            let text = err.to_string();
            assert!(text.contains(key) && text.contains(says), "{sync}: {text}");
        }
        // Unset, the new keys leave the config's hash (and so every existing dataset) as it was.
        let phase =
            Config::parse(&format!("{features}[sync]\nphase = \"start\"\n")).expect("start");
        assert_eq!(phase.hash(), Config::parse(features).expect("plain").hash());
    }
}
