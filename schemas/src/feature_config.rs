//! `[features."<name>"]`: where one output feature comes from. The TOML keys (`array`, `topic`,
//! `sources`, `image`, `from`) cover four exclusive kinds of source; they are resolved into one
//! [`FeatureSource`] when the config is read, so every reader of the config matches on the kind.

use std::collections::BTreeMap;

use dpdata_media::images::{FrameFormat, DEFAULT_JPEG_QUALITY};
use serde::{Deserialize, Serialize};

use crate::log_config::SyncMethod;
use crate::{Error, Result};

/// Where one output feature comes from, and how a log samples it onto the frame grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(into = "FeatureToml")]
pub struct FeatureConfig {
    /// The kind of source and what it names.
    pub source: FeatureSource,
    /// Logs: how this feature is sampled onto the frame grid (overrides `sync.method`).
    pub sync: Option<SyncMethod>,
    /// Logs: the oldest sample a frame may use, in seconds (overrides `sync.max_staleness`).
    pub max_staleness: Option<f64>,
    /// Per-dim names written to `meta/info.json`.
    pub names: Option<Vec<String>>,
    /// How an image feature's frames are stored in the data files (`image_format`, with
    /// `jpeg_quality`): PNG unless set.
    pub image_format: FrameFormat,
}

/// The values of `image_format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum ImageFormatName {
    Png,
    Jpeg,
    Source,
}

/// The four exclusive kinds of feature source.
#[derive(Debug, Clone, PartialEq)]
pub enum FeatureSource {
    /// Arrays of a zarr store or columns of a LeRobot dataset, concatenated in order.
    Arrays(Vec<ArraySlice>),
    /// Message fields of log topics, concatenated in order.
    Topics(Vec<TopicFields>),
    /// A log's camera topic (`sensor_msgs/Image` or `CompressedImage`) as an RGB image.
    Camera {
        /// The camera topic.
        topic: String,
        /// Output height in pixels.
        height: u32,
        /// Output width in pixels.
        width: u32,
    },
    /// A log feature computed from another instead of read.
    Derived {
        /// What is computed.
        from: Derived,
        /// The state feature it is computed from; unset = `chunks.relative_to`.
        state: Option<String>,
    },
}

/// A feature computed from another.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Derived {
    /// The state one frame later (the last frame of each episode is dropped).
    NextState,
}

/// One array (zarr `data/<array>`) or column (LeRobot) of a concatenated feature.
#[derive(Debug, Clone, PartialEq)]
pub struct ArraySlice {
    /// The array or column name.
    pub array: String,
    /// Which dims of it (after flattening each row) to keep, in order; all when unset.
    pub dims: Option<Vec<usize>>,
}

/// One topic of a concatenated log feature.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicFields {
    /// The topic.
    pub topic: String,
    /// Field paths into its messages (`position{j1,j2}`, `pose.orientation`, `data[0:7]`),
    /// concatenated in order.
    pub fields: Vec<String>,
    /// Which dims of the fields, flattened, to keep; all when unset.
    pub dims: Option<Vec<usize>>,
}

impl FeatureSource {
    /// The topics the feature reads, in order.
    pub fn topics(&self) -> Vec<&str> {
        match self {
            FeatureSource::Topics(topics) => topics.iter().map(|t| t.topic.as_str()).collect(),
            FeatureSource::Camera { topic, .. } => vec![topic.as_str()],
            FeatureSource::Arrays(_) | FeatureSource::Derived { .. } => Vec::new(),
        }
    }

    /// The arrays the feature reads, in order.
    pub fn arrays(&self) -> Vec<&str> {
        match self {
            FeatureSource::Arrays(arrays) => arrays.iter().map(|a| a.array.as_str()).collect(),
            _ => Vec::new(),
        }
    }
}

/// The TOML form of a feature, as written in `dpdata.toml`; an entry of `sources = [...]` has the
/// same form, with only `array`/`dims` or `topic`/`fields` set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct FeatureToml {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    array: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dims: Option<Vec<usize>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    topic: Option<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    fields: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    sources: Vec<FeatureToml>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    image: Option<[u32; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sync: Option<SyncMethod>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max_staleness: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    from: Option<Derived>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    state: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    names: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    image_format: Option<ImageFormatName>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    jpeg_quality: Option<u8>,
}

/// Deserializes `[features]`, resolving each feature's kind with errors that name its key.
pub(crate) fn deserialize_features<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<BTreeMap<String, FeatureConfig>, D::Error> {
    BTreeMap::<String, FeatureToml>::deserialize(d)?
        .into_iter()
        .map(|(name, toml)| {
            let feature = FeatureConfig::resolve(&name, toml).map_err(serde::de::Error::custom)?;
            Ok((name, feature))
        })
        .collect()
}

impl FeatureConfig {
    fn resolve(name: &str, toml: FeatureToml) -> Result<FeatureConfig> {
        let key = format!("features.\"{name}\"");
        let image_format = image_format(&key, &toml)?;
        if image_format != FrameFormat::Png && (toml.from.is_some() || !toml.fields.is_empty()) {
            return Err(Error::config(
                format!("{key}.image_format"),
                "is for a camera (`topic` with `image = [H, W]`) or an image array",
            ));
        }
        let inline = FeatureToml {
            array: toml.array,
            dims: toml.dims,
            topic: toml.topic,
            fields: toml.fields,
            ..FeatureToml::default()
        };
        let has_inline = inline != FeatureToml::default();
        let listed = !toml.sources.is_empty();
        if let Some(from) = toml.from {
            if has_inline || listed || toml.image.is_some() {
                return Err(Error::config(
                    key,
                    "a derived feature (`from`) has no `array`, `topic`, `image` or `sources`",
                ));
            }
            return Ok(FeatureConfig {
                source: FeatureSource::Derived {
                    from,
                    state: toml.state,
                },
                sync: toml.sync,
                max_staleness: toml.max_staleness,
                names: toml.names,
                image_format,
            });
        }
        if toml.state.is_some() {
            return Err(Error::config(
                format!("{key}.state"),
                "names the state of a derived feature: it goes with `from = \"next_state\"`",
            ));
        }
        let sources = match (has_inline, listed) {
            (true, true) => return Err(Error::config(
                key,
                "set either `array`/`topic` (with `dims`/`fields`) or `sources = [...]`, not both",
            )),
            (false, false) => return Err(Error::config(
                key,
                "no source: add `array = \"<name>\"`, `topic = \"/<topic>\"` or `sources = [...]`",
            )),
            (true, false) => vec![inline],
            (false, true) => toml.sources,
        };
        let at = |i: usize| match listed {
            true => format!("{key}.sources[{i}]"),
            false => key.clone(),
        };
        let mut arrays = Vec::new();
        let mut topics = Vec::new();
        for (i, source) in sources.into_iter().enumerate() {
            let feature_only = FeatureToml {
                array: None,
                dims: None,
                topic: None,
                fields: Vec::new(),
                ..source.clone()
            };
            if feature_only != FeatureToml::default() {
                return Err(Error::config(
                    at(i),
                    "a source takes only `array` (with `dims`) or `topic` (with `fields`, `dims`); the other keys belong to the feature",
                ));
            }
            match (source.array, source.topic) {
                (Some(_), Some(_)) => {
                    return Err(Error::config(at(i), "set `array` or `topic`, not both"))
                }
                (None, None) => {
                    return Err(Error::config(at(i), "needs `array = ...` or `topic = ...`"))
                }
                (Some(_), None) if !source.fields.is_empty() => {
                    return Err(Error::config(
                        at(i),
                        "`fields` select message fields of a `topic`; an `array` takes `dims`",
                    ))
                }
                (Some(array), None) => arrays.push(ArraySlice {
                    array,
                    dims: source.dims,
                }),
                (None, Some(_)) if source.fields.is_empty() && toml.image.is_none() => {
                    return Err(Error::config(
                        at(i),
                        "a topic needs `fields = [...]` (for example [\"position\"]), or `image = [H, W]` for a camera",
                    ))
                }
                (None, Some(topic)) => topics.push(TopicFields {
                    topic,
                    fields: source.fields,
                    dims: source.dims,
                }),
            }
        }
        if let Some(sides) = toml.image {
            for side in sides {
                crate::limits::check_range(
                    &format!("{key}.image"),
                    side,
                    1,
                    crate::limits::MAX_IMAGE_SIDE,
                    "pixels a side",
                )?;
            }
        }
        let source = match (toml.image, arrays.is_empty(), topics.len()) {
            (Some([height, width]), true, 1) if topics[0].fields.is_empty() => {
                FeatureSource::Camera {
                    topic: topics.remove(0).topic,
                    height,
                    width,
                }
            }
            (Some(_), _, _) => {
                return Err(Error::config(
                    format!("{key}.image"),
                    "an image feature reads exactly one camera `topic`, without `fields`",
                ))
            }
            (None, false, 0) => FeatureSource::Arrays(arrays),
            (None, true, _) if image_format != FrameFormat::Png => {
                return Err(Error::config(
                    format!("{key}.image_format"),
                    "is for a camera (`topic` with `image = [H, W]`) or an image array",
                ))
            }
            (None, true, _) => FeatureSource::Topics(topics),
            (None, false, _) => {
                return Err(Error::config(
                    key,
                    "mixes arrays and topics: an input has one or the other, so a feature reads arrays only or topics only",
                ))
            }
        };
        Ok(FeatureConfig {
            source,
            sync: toml.sync,
            max_staleness: toml.max_staleness,
            names: toml.names,
            image_format,
        })
    }
}

/// The frame format of `image_format` and `jpeg_quality` (1-100, for `jpeg` and `source`).
fn image_format(key: &str, toml: &FeatureToml) -> Result<FrameFormat> {
    if let Some(quality) = toml.jpeg_quality {
        crate::limits::check_range(
            &format!("{key}.jpeg_quality"),
            quality,
            1,
            100,
            "(JPEG quality)",
        )?;
    }
    let quality = toml.jpeg_quality.unwrap_or(DEFAULT_JPEG_QUALITY);
    match (toml.image_format, toml.jpeg_quality) {
        (Some(ImageFormatName::Jpeg), _) => Ok(FrameFormat::Jpeg(quality)),
        (Some(ImageFormatName::Source), _) => Ok(FrameFormat::Source(quality)),
        (_, Some(_)) => Err(Error::config(
            format!("{key}.jpeg_quality"),
            "sets the quality of `image_format = \"jpeg\"` or `\"source\"`",
        )),
        (Some(ImageFormatName::Png) | None, None) => Ok(FrameFormat::Png),
    }
}

/// The TOML keys of a frame format: none for PNG, the default.
fn image_format_keys(format: FrameFormat) -> (Option<ImageFormatName>, Option<u8>) {
    match format {
        FrameFormat::Png => (None, None),
        FrameFormat::Jpeg(q) => (Some(ImageFormatName::Jpeg), Some(q)),
        FrameFormat::Source(q) => (Some(ImageFormatName::Source), Some(q)),
    }
}

impl From<FeatureConfig> for FeatureToml {
    fn from(feature: FeatureConfig) -> FeatureToml {
        let (image_format, jpeg_quality) = image_format_keys(feature.image_format);
        let toml = FeatureToml {
            sync: feature.sync,
            max_staleness: feature.max_staleness,
            names: feature.names,
            image_format,
            jpeg_quality,
            ..FeatureToml::default()
        };
        let entries: Vec<FeatureToml> = match feature.source {
            FeatureSource::Arrays(arrays) => arrays
                .into_iter()
                .map(|a| FeatureToml {
                    array: Some(a.array),
                    dims: a.dims,
                    ..FeatureToml::default()
                })
                .collect(),
            FeatureSource::Topics(topics) => topics
                .into_iter()
                .map(|t| FeatureToml {
                    topic: Some(t.topic),
                    fields: t.fields,
                    dims: t.dims,
                    ..FeatureToml::default()
                })
                .collect(),
            FeatureSource::Camera {
                topic,
                height,
                width,
            } => {
                return FeatureToml {
                    topic: Some(topic),
                    image: Some([height, width]),
                    ..toml
                }
            }
            FeatureSource::Derived { from, state } => {
                return FeatureToml {
                    from: Some(from),
                    state,
                    ..toml
                }
            }
        };
        // One source is written inline (`array = ...`), several as `sources = [...]`.
        match <[FeatureToml; 1]>::try_from(entries) {
            Ok([one]) => FeatureToml {
                array: one.array,
                dims: one.dims,
                topic: one.topic,
                fields: one.fields,
                ..toml
            },
            Err(entries) => FeatureToml {
                sources: entries,
                ..toml
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::Config;

    use super::*;

    fn feature(body: &str) -> Result<FeatureConfig> {
        let mut config = Config::parse(&format!("[features.f]\n{body}\n"))?;
        Ok(config.features.remove("f").expect("feature f"))
    }

    #[test]
    fn image_format_resolves_and_round_trips_and_bad_uses_are_named() {
        let camera = "topic = \"/cam\"\nimage = [48, 64]\n";
        let format = |extra: &str| feature(&format!("{camera}{extra}")).map(|f| f.image_format);
        assert_eq!(format("").expect("png"), FrameFormat::Png);
        assert_eq!(
            format("image_format = \"png\"").expect("png"),
            FrameFormat::Png
        );
        assert_eq!(
            format("image_format = \"jpeg\"").expect("jpeg"),
            FrameFormat::Jpeg(DEFAULT_JPEG_QUALITY)
        );
        assert_eq!(
            format("image_format = \"source\"\njpeg_quality = 80").expect("source"),
            FrameFormat::Source(80)
        );
        // Written back as the keys it was read from; PNG, the default, as none.
        let jpeg = feature(&format!(
            "{camera}image_format = \"jpeg\"\njpeg_quality = 70"
        ))
        .expect("jpeg");
        let text = toml::to_string(&jpeg).expect("toml");
        assert!(
            text.contains("image_format = \"jpeg\"") && text.contains("jpeg_quality = 70"),
            "{text}"
        );
        let png = toml::to_string(&feature(camera).expect("png")).expect("toml");
        assert!(!png.contains("image_format") && !png.contains("jpeg_quality"));
        let array = feature("array = \"img\"\nimage_format = \"jpeg\"").expect("array");
        assert_eq!(array.image_format, FrameFormat::Jpeg(DEFAULT_JPEG_QUALITY));
        for (body, key, says) in [
            (
                format!("{camera}jpeg_quality = 90"),
                "jpeg_quality",
                "sets the quality of",
            ),
            (
                format!("{camera}image_format = \"jpeg\"\njpeg_quality = 0"),
                "jpeg_quality",
                "0 is outside 1..=100",
            ),
            (
                "topic = \"/joint\"\nfields = [\"position\"]\nimage_format = \"jpeg\"".into(),
                "image_format",
                "is for a camera",
            ),
            (
                "from = \"next_state\"\nimage_format = \"source\"".into(),
                "image_format",
                "is for a camera",
            ),
        ] {
            let error = feature(&body).expect_err(&body).to_string();
            assert!(
                error.contains(&format!("features.\"f\".{key}")) && error.contains(says),
                "{body}: {error}"
            );
        }
        let video = Config::parse(&format!(
            "[output]\nimages = \"video\"\n[features.f]\n{camera}image_format = \"jpeg\"\n"
        ))
        .expect_err("image_format with video")
        .to_string();
        assert!(
            video.contains("features.\"f\".image_format") && video.contains("mp4"),
            "{video}"
        );
        let bad = feature(&format!("{camera}image_format = \"webp\""))
            .expect_err("webp")
            .to_string();
        assert!(bad.contains("webp") && bad.contains("jpeg"), "{bad}");
    }

    #[test]
    fn each_kind_resolves_from_its_keys() {
        let arrays = feature("sources = [{ array = \"y\", dims = [1] }, { array = \"z\" }]")
            .expect("arrays");
        assert_eq!(
            arrays.source,
            FeatureSource::Arrays(vec![
                ArraySlice {
                    array: "y".into(),
                    dims: Some(vec![1])
                },
                ArraySlice {
                    array: "z".into(),
                    dims: None
                },
            ])
        );
        let topics = feature("topic = \"/joint\"\nfields = [\"position\"]\nsync = \"linear\"")
            .expect("topics");
        assert_eq!(topics.source.topics(), ["/joint"]);
        assert_eq!(topics.sync, Some(SyncMethod::Linear));
        let camera = feature("topic = \"/cam\"\nimage = [48, 64]").expect("camera");
        assert_eq!(
            camera.source,
            FeatureSource::Camera {
                topic: "/cam".into(),
                height: 48,
                width: 64
            }
        );
        let derived = feature("from = \"next_state\"\nstate = \"s\"");
        // `state` must name a configured feature: the config's own check, after resolving.
        assert!(derived
            .expect_err("no s")
            .to_string()
            .contains("no feature `s`"));
    }

    #[test]
    fn mixed_or_misplaced_keys_are_refused_with_their_key() {
        for (body, key, says) in [
            (
                "array = \"x\"\nsources = [{ array = \"y\" }]",
                "features.\"f\"",
                "not both",
            ),
            ("dims = [0]", "features.\"f\"", "needs `array"),
            (
                "sources = [{ array = \"a\" }, { topic = \"/t\", fields = [\"x\"] }]",
                "features.\"f\"",
                "mixes arrays and topics",
            ),
            (
                "sources = [{ topic = \"/t\" }]",
                "sources[0]",
                "a topic needs `fields",
            ),
            (
                "array = \"img\"\nimage = [4, 4]",
                "features.\"f\".image",
                "one camera `topic`",
            ),
            (
                "array = \"a\"\nstate = \"s\"",
                "features.\"f\".state",
                "next_state",
            ),
            (
                "from = \"next_state\"\ntopic = \"/t\"",
                "features.\"f\"",
                "derived feature",
            ),
            (
                "sources = [{ topic = \"/cam\", image = [4, 4] }]",
                "sources[0]",
                "belong to the feature",
            ),
        ] {
            let text = feature(body).expect_err(body).to_string();
            assert!(text.contains(key) && text.contains(says), "{body}: {text}");
        }
    }

    #[test]
    fn every_kind_renders_back_to_the_same_feature() {
        for body in [
            "array = \"x\"\ndims = [0, 2]\nnames = [\"a\", \"b\"]",
            "sources = [{ array = \"y\", dims = [1] }, { array = \"z\" }]",
            "topic = \"/j\"\nfields = [\"position{j1}\"]\nmax_staleness = 0.2",
            "sources = [{ topic = \"/a\", fields = [\"x\"] }, { topic = \"/b\", fields = [\"y\"], dims = [0] }]",
            "topic = \"/cam\"\nimage = [8, 8]\nsync = \"nearest\"",
        ] {
            let config = Config::parse(&format!("[features.f]\n{body}\n")).expect(body);
            let rendered = Config::parse(&config.render()).expect("rendered parses");
            assert_eq!(rendered, config, "{body}");
        }
    }
}
