//! The `[features]` of a config as a plan over topics: which field paths of which topic feed which
//! feature, how each is synchronized, and which features are derived.

use std::path::Path;

use dpdata_media::images::FrameFormat;
use dpdata_schemas::config::{Config, Derived, FeatureSource as ConfigSource, SyncMethod};

use crate::message::path::FieldPath;
use crate::{Error, Result};

/// A vector source: numbers from one topic.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorSource {
    /// The topic.
    pub topic: String,
    /// Field paths, concatenated.
    pub fields: Vec<FieldPath>,
    /// Which of the concatenated numbers to keep; all when unset.
    pub dims: Option<Vec<usize>>,
    /// Index of this source's series in a [`super::collect::Collected`].
    pub slot: usize,
}

/// Where a feature's values come from.
#[derive(Debug, Clone, PartialEq)]
pub enum FeatureSource {
    /// Numbers from topics, concatenated.
    Vector(Vec<VectorSource>),
    /// A camera topic, decoded to RGB `height x width`.
    Image {
        /// The topic.
        topic: String,
        /// Output rows.
        height: u32,
        /// Output columns.
        width: u32,
        /// Index of the image series in a [`super::collect::Collected`].
        slot: usize,
        /// How the frames are stored.
        format: FrameFormat,
    },
    /// The named feature one frame later.
    NextState(String),
}

/// One feature of a log ingest.
#[derive(Debug, Clone, PartialEq)]
pub struct LogFeature {
    /// Output name.
    pub name: String,
    /// Its source.
    pub source: FeatureSource,
    /// Synchronization method.
    pub method: SyncMethod,
    /// Oldest usable sample, ns.
    pub max_staleness_ns: Option<i64>,
    /// Per-dim names.
    pub names: Option<Vec<String>>,
}

/// Every feature of a log ingest, with the number of series slots they use.
#[derive(Debug, Clone, PartialEq)]
pub struct LogPlan {
    /// Features in output order.
    pub features: Vec<LogFeature>,
    /// Vector series slots.
    pub vector_slots: usize,
    /// Image series slots.
    pub image_slots: usize,
    /// The feature whose messages set the frame times (`sync.reference`), by index.
    pub reference: Option<usize>,
}

impl LogPlan {
    /// Plans the features of `config` for log input `input`.
    pub fn new(config: &Config, input: &Path) -> Result<LogPlan> {
        if config.features.is_empty() {
            return Err(Error::input(
                input,
                "a log input needs [features] in the config mapping topics to features (see presets/sample.toml; `dpdata inspect` lists the topics)",
            ));
        }
        let mut plan = LogPlan {
            features: Vec::new(),
            vector_slots: 0,
            image_slots: 0,
            reference: None,
        };
        for (name, feature) in &config.features {
            let key = format!("features.\"{name}\"");
            let source = match &feature.source {
                ConfigSource::Derived {
                    from: Derived::NextState,
                    state,
                } => {
                    let state = state
                        .clone()
                        .unwrap_or_else(|| config.chunks.relative_to.clone());
                    match config.features.get(&state).map(|f| &f.source) {
                        Some(ConfigSource::Topics(_)) => {}
                        _ => {
                            return Err(Error::input(
                                input,
                                format!("{key}: `from = \"next_state\"` needs `{state}` to be a vector feature read from a topic (set `state = ...`)"),
                            ))
                        }
                    }
                    FeatureSource::NextState(state)
                }
                ConfigSource::Camera {
                    topic,
                    height,
                    width,
                } => {
                    plan.image_slots += 1;
                    FeatureSource::Image {
                        topic: topic.clone(),
                        height: *height,
                        width: *width,
                        slot: plan.image_slots - 1,
                        format: feature.image_format,
                    }
                }
                ConfigSource::Arrays(_) => {
                    return Err(Error::input(
                        input,
                        format!(
                            "{key} reads array `{}`, but a log has topics (map it with `topic = ...` and `fields = [...]`)",
                            feature.source.arrays().join("`, `")
                        ),
                    ));
                }
                ConfigSource::Topics(topics) => {
                    let mut vectors = Vec::new();
                    for source in topics {
                        let fields = source
                            .fields
                            .iter()
                            .map(|f| FieldPath::parse(f))
                            .collect::<std::result::Result<Vec<_>, _>>()
                            .map_err(|e| Error::input(input, format!("{key}: {e}")))?;
                        vectors.push(VectorSource {
                            topic: source.topic.clone(),
                            fields,
                            dims: source.dims.clone(),
                            slot: plan.vector_slots,
                        });
                        plan.vector_slots += 1;
                    }
                    FeatureSource::Vector(vectors)
                }
            };
            plan.features.push(LogFeature {
                name: name.clone(),
                source,
                method: feature.sync.unwrap_or(config.sync.method),
                max_staleness_ns: feature
                    .max_staleness
                    .or(config.sync.max_staleness)
                    .map(|s| (s * 1e9).round() as i64),
                names: feature.names.clone(),
            });
        }
        if let Some(name) = &config.sync.reference {
            let at = plan.features.iter().position(|f| f.name == *name);
            plan.reference = match at.map(|at| (at, &plan.features[at].source)) {
                Some((at, FeatureSource::Vector(sources))) if sources.len() == 1 => Some(at),
                Some((at, FeatureSource::Image { .. })) => Some(at),
                _ => {
                    return Err(Error::input(
                        input,
                        format!("sync.reference: `{name}` must be a feature read from one topic, so its messages can set the frame times"),
                    ))
                }
            };
        }
        Ok(plan)
    }

    /// Every topic a feature reads.
    pub fn topics(&self) -> Vec<&str> {
        let mut topics: Vec<&str> = self
            .features
            .iter()
            .flat_map(|f| match &f.source {
                FeatureSource::Vector(sources) => {
                    sources.iter().map(|s| s.topic.as_str()).collect()
                }
                FeatureSource::Image { topic, .. } => vec![topic.as_str()],
                FeatureSource::NextState(_) => Vec::new(),
            })
            .collect();
        topics.sort_unstable();
        topics.dedup();
        topics
    }
}
