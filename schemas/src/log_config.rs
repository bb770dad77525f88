//! The `[sync]` and `[episodes]` tables of `dpdata.toml`: how the topics of a log are sampled onto a
//! fixed frame grid, and how a log is cut into episodes.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Which timestamp a message is placed at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// The time the message was logged (MCAP `log_time`).
    #[default]
    LogTime,
    /// The time the publisher stamped on the record (MCAP `publish_time`).
    PublishTime,
    /// The message's own `header.stamp` (falls back to `log_time` for messages without a header).
    HeaderStamp,
}

/// How a feature's samples become one value per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SyncMethod {
    /// The latest sample at or before the frame time (no look-ahead).
    #[default]
    Asof,
    /// The sample closest in time (ties: the earlier).
    Nearest,
    /// Linear interpolation between the samples around the frame time; quaternions are slerped.
    Linear,
}

/// What happens to a frame whose sample is older than `max_staleness`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OnStale {
    /// The frame is left out; the episode goes on.
    #[default]
    Drop,
    /// The episode ends before the frame and a new one starts after the stale stretch.
    Split,
}

/// Where a fixed frame grid puts its ticks within one frame period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GridPhase {
    /// The first tick at the window's start (the latest first message of the mapped topics).
    #[default]
    Start,
    /// The offset within one period that gives the least staleness summed over every source.
    LeastStale,
}

impl GridPhase {
    fn is_start(&self) -> bool {
        *self == GridPhase::Start
    }
}

/// `[sync]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyncConfig {
    /// The timestamp used for every message.
    pub clock: Clock,
    /// The default method of every feature.
    pub method: SyncMethod,
    /// The oldest sample a frame may use, in seconds; unset = no limit (staleness is still reported).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_staleness: Option<f64>,
    /// What a stale frame does.
    pub on_stale: OnStale,
    /// The feature whose messages set the frame times (one frame per message, resampled to the
    /// fps); unset = a fixed grid at the fps.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference: Option<String>,
    /// Where the fixed grid's ticks fall within a frame period (without `reference`).
    #[serde(skip_serializing_if = "GridPhase::is_start")]
    pub phase: GridPhase,
}

impl Default for SyncConfig {
    fn default() -> Self {
        SyncConfig {
            clock: Clock::LogTime,
            method: SyncMethod::Asof,
            max_staleness: None,
            on_stale: OnStale::Drop,
            reference: None,
            phase: GridPhase::Start,
        }
    }
}

/// Checks that `seconds` (at config key `key`) is a positive, finite duration.
pub(crate) fn check_seconds(key: &str, seconds: f64) -> Result<()> {
    if seconds.is_finite() && seconds > 0.0 {
        Ok(())
    } else {
        Err(Error::config(key, "must be a positive number of seconds"))
    }
}

impl SyncConfig {
    pub(crate) fn validate(&self) -> Result<()> {
        self.max_staleness
            .map_or(Ok(()), |s| check_seconds("sync.max_staleness", s))
    }
}

/// How a log is cut into episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeSplit {
    /// One episode per input file.
    #[default]
    File,
    /// A new episode after a stretch of `gap` seconds without any message on a mapped topic.
    Gap,
    /// A new episode at every message on `marker_topic`.
    Marker,
}

/// `[episodes]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// How episodes are delimited.
    pub split: EpisodeSplit,
    /// Seconds of silence that end an episode (`split = "gap"`).
    pub gap: f64,
    /// The topic whose messages start episodes (`split = "marker"`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub marker_topic: Option<String>,
    /// Trim the frames at the start and end of each episode where this feature does not change.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trim_idle: Option<String>,
    /// The largest per-dim change that still counts as idle.
    pub idle_tolerance: f64,
    /// Episodes shorter than this many frames (after trimming) are skipped and reported.
    pub min_frames: usize,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            split: EpisodeSplit::File,
            gap: 1.0,
            marker_topic: None,
            trim_idle: None,
            idle_tolerance: 1e-6,
            min_frames: 1,
        }
    }
}

impl EpisodeConfig {
    pub(crate) fn validate(&self) -> Result<()> {
        check_seconds("episodes.gap", self.gap)?;
        if self.split == EpisodeSplit::Marker && self.marker_topic.is_none() {
            return Err(Error::config(
                "episodes.marker_topic",
                "split = \"marker\" needs the topic whose messages start episodes",
            ));
        }
        if self.idle_tolerance.is_nan() || self.idle_tolerance < 0.0 {
            return Err(Error::config(
                "episodes.idle_tolerance",
                "must be zero or positive",
            ));
        }
        Ok(())
    }
}
