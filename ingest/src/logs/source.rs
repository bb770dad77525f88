//! One log input (an MCAP file, a ROS bag) as the pipeline sees it: opened with the config's plan,
//! read into per-topic series, and cut into prepared episodes with its report.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use dpdata_schemas::config::Config;
use dpdata_schemas::frames::FrameSpill;
use dpdata_schemas::lerobot::{PreparedEpisode, SpilledColumns};
use dpdata_schemas::{DatasetSpec, Episode, EpisodeOrigin, FeatureSpec};

use super::collect::reread_images;
use super::{
    build, collect, feature_specs, frames, Collected, FeatureError, LogOutcome, LogPlan, LogReport,
};
use crate::kind::SourceKind;
use crate::{Error, Result};

/// Log files read and cut into episodes in parallel, this many at a time.
pub const LOG_BATCH: usize = 8;

/// A log input with the plan that maps its topics to features.
#[derive(Debug, Clone)]
pub struct LogSource {
    path: PathBuf,
    kind: SourceKind,
    plan: Arc<LogPlan>,
}

impl LogSource {
    /// Plans `config`'s features for the log at `path`, or takes `shared`'s plan (every log of
    /// one config has the same, so a folder of thousands of logs holds one) and leaves it there; the
    /// dataset spec's features stay empty until a log's messages show their sizes
    /// ([`LogSource::feature_specs`]).
    pub fn open(
        path: &Path,
        kind: SourceKind,
        config: &Config,
        shared: &mut Option<Arc<LogPlan>>,
    ) -> Result<(LogSource, DatasetSpec)> {
        let fps = config.fps.ok_or_else(|| {
            Error::input(path, "a log input needs `fps` in the config: the frame rate of the synchronized episodes")
        })?;
        let plan = match shared {
            Some(plan) => plan.clone(),
            None => shared.insert(Arc::new(LogPlan::new(config, path)?)).clone(),
        };
        let spec = DatasetSpec {
            fps,
            robot_type: config.robot_type.clone(),
            features: Vec::new(),
        };
        let source = LogSource {
            path: path.to_path_buf(),
            kind,
            plan,
        };
        Ok((source, spec))
    }

    fn feature_error(&self, source: FeatureError) -> Error {
        Error::Feature {
            path: self.path.clone(),
            error: source,
        }
    }

    /// Reads every message the plan needs, into series per feature source.
    pub fn read(&self, config: &Config) -> Result<Collected> {
        collect(
            &self.path,
            self.kind,
            &self.plan,
            config.sync.clock,
            config.episodes.marker_topic.as_deref(),
        )
    }

    /// The features `collected` shows (their widths and image sizes).
    pub fn feature_specs(&self, collected: &Collected) -> Result<Vec<FeatureSpec>> {
        feature_specs(&self.plan, collected).map_err(|source| self.feature_error(source))
    }

    /// Cuts the log into episodes of `spec` (input `index` in their origins), validated and with
    /// their stats, and says what happened; `collected` is the log already read, if it was. The
    /// camera frames are spilled to a file in `scratch` (a folder on the output's disk).
    pub fn episodes(
        &self,
        index: usize,
        config: &Config,
        spec: &DatasetSpec,
        collected: Option<Collected>,
        scratch: &Path,
    ) -> Result<(Vec<PreparedEpisode>, LogOutcome)> {
        let collected = match collected {
            Some(c) => c,
            None => self.read(config)?,
        };
        if self.feature_specs(&collected)? != spec.features {
            return Err(Error::input(
                &self.path,
                "its topics give features of other sizes than the first log's: every input of one dataset must map to the same features",
            ));
        }
        let (mut cut, sync) = build(&self.plan, &collected, config, spec.fps, &spec.features)
            .map_err(|source| self.feature_error(source))?;
        let how = (config.sync.clock, config.episodes.marker_topic.as_deref());
        let mut spill = FrameSpill::create_in(scratch)?;
        let spilled = frames::encode(
            &self.path,
            &self.plan,
            &collected,
            &mut cut,
            &mut spill,
            |wanted, on_payload| match collected.reread {
                Some(reader) => {
                    reread_images(&self.path, &self.plan, how, reader, wanted, on_payload)
                }
                None => Err(Error::input(
                    &self.path,
                    "its camera payloads were neither held nor can the file be read again",
                )),
            },
        )?;
        let store = spill.finish()?;
        let task = config.task.clone().unwrap_or_else(|| "default".into());
        let mut episodes = Vec::with_capacity(cut.len());
        for (k, (episode, columns)) in cut.into_iter().zip(spilled).enumerate() {
            let context = format!("{} episode {k}", self.path.display());
            let episode = Episode {
                task: task.clone(),
                length: episode.length,
                columns: episode.columns,
                origin: EpisodeOrigin {
                    input: index,
                    source_episode: k,
                    from_frame: episode.ticks.start,
                    to_frame: episode.ticks.end,
                },
            };
            // Validated and its stats computed here, on a pool thread, so the writer only writes.
            let spilled = SpilledColumns {
                store: store.clone(),
                columns,
            };
            episodes.push(PreparedEpisode::spilled(spec, episode, spilled, &context)?);
        }
        let mut warnings = collected.warnings.clone();
        if let Some(why) = &collected.truncated {
            warnings.push(format!(
                "truncated: {why}; every complete message before it was read"
            ));
        }
        warnings.extend(sync.skipped.iter().cloned());
        warnings.extend(sync.warnings.iter().cloned());
        for counts in collected.topics.values().filter(|c| c.mapped) {
            for (reason, n) in &counts.skipped {
                warnings.push(format!("{}: {n} messages skipped: {reason}", counts.topic));
            }
        }
        let outcome = LogOutcome {
            warnings,
            truncated: collected.truncated.is_some(),
            log: LogReport {
                reader: collected.reader,
                topics: collected.topics,
                sync,
            },
        };
        Ok((episodes, outcome))
    }
}
