//! Collected series to episodes: windows (per file, split on gaps or at markers), a fixed frame grid
//! per window, every feature sampled onto it, stale frames dropped or split off, actions derived from
//! the next state, idle frames trimmed.

use std::ops::Range;

use dpdata_schemas::config::{Config, EpisodeSplit, GridPhase, OnStale, SyncMethod};
use dpdata_schemas::{Column, FeatureSpec};
use serde::{Deserialize, Serialize};

use super::collect::{Collected, ImageSeries};
use super::plan::{FeatureSource, LogFeature, LogPlan, VectorSource};
use super::sync::{
    grid, least_stale_phase, median, period_ns, reference_ticks, sample, sample_indices, Series,
    MAX_FRAMES,
};
use crate::error::FeatureError;

/// How far one feature source's samples were from the frames that used them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Staleness {
    /// The feature.
    pub feature: String,
    /// The topic.
    pub topic: String,
    /// The method.
    pub method: SyncMethod,
    /// Largest staleness over the kept frames, seconds.
    pub max_s: f64,
    /// Mean staleness over the kept frames, seconds.
    pub mean_s: f64,
    /// Median staleness over the kept frames, seconds.
    pub median_s: f64,
    /// Kept frames whose sample is more than half a frame period old.
    pub late_frames: usize,
    /// `late_frames` over the kept frames.
    pub late_share: f64,
}

/// The staleness of one feature source over the kept frames, gathered across windows.
struct StalenessTally {
    feature: String,
    topic: String,
    method: SyncMethod,
    /// Per kept frame, ns.
    ages: Vec<i64>,
}

impl StalenessTally {
    /// Max, mean, median and the share of frames older than `half_period` (ns).
    fn summary(mut self, half_period: i64) -> Staleness {
        let n = self.ages.len();
        let total: f64 = self.ages.iter().map(|&a| a as f64).sum();
        let max = self.ages.iter().copied().max().unwrap_or(0);
        let late = self.ages.iter().filter(|&&a| a > half_period).count();
        Staleness {
            max_s: max as f64 * 1e-9,
            mean_s: if n > 0 { total * 1e-9 / n as f64 } else { 0.0 },
            median_s: median(&mut self.ages).unwrap_or(0.0) * 1e-9,
            late_frames: late,
            late_share: if n > 0 { late as f64 / n as f64 } else { 0.0 },
            feature: self.feature,
            topic: self.topic,
            method: self.method,
        }
    }
}

/// The share of a file's frames taking a sample more than half a frame period old at which the
/// report warns (a median staleness over half a period is always past it).
const LATE_SHARE_WARNING: f64 = 0.1;

impl Staleness {
    /// The report's warning that this source pairs badly with the frames.
    fn late_warning(&self, half_period: i64) -> String {
        format!(
            "features.\"{}\" from {}: {} frames ({:.0} %) use a sample more than half a frame period ({:.1} ms) old, median staleness {:.1} ms (at the frame rate, the message of the step before): set [sync] reference = \"<the feature whose messages come last in each step>\", [sync] phase = \"least_stale\", or sync = \"nearest\" on the feature",
            self.feature,
            self.topic,
            self.late_frames,
            self.late_share * 100.0,
            half_period as f64 * 1e-6,
            self.median_s * 1e3,
        )
    }
}

/// What synchronization did to one file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct SyncReport {
    /// Windows the file was cut into (one unless split on gaps or markers).
    pub windows: usize,
    /// Frame ticks on the grids.
    pub ticks: usize,
    /// Ticks dropped (or split at) because a sample was missing or too old.
    pub stale_ticks: usize,
    /// Frames with `sync.reference` where the reference had no message (counted in `stale_ticks` too).
    pub missing_reference_ticks: usize,
    /// Frames trimmed as idle.
    pub trimmed_frames: usize,
    /// Per feature source.
    pub staleness: Vec<Staleness>,
    /// Windows or runs that gave no episode, and why.
    pub skipped: Vec<String>,
    /// Features that pair badly with the frames: at least a tenth of the frames use a sample more than
    /// half a frame period old (always so when the median staleness is past half a period).
    pub warnings: Vec<String>,
}

/// One episode cut from a file: its frames' columns in plan order.
#[derive(Debug, Clone, PartialEq)]
pub struct LogEpisode {
    /// Frames.
    pub length: usize,
    /// Columns, one per planned feature; an image column stays empty until
    /// [`super::frames::encode`] fills it from `pending`.
    pub columns: Vec<Column>,
    /// The image columns still to encode.
    pub pending: Vec<PendingImages>,
    /// The first and one-past-last tick of the file's frame grid it covers.
    pub ticks: Range<usize>,
}

/// An image column whose frames are not encoded yet.
#[derive(Debug, Clone, PartialEq)]
pub struct PendingImages {
    /// The column (and the plan's feature) it fills.
    pub column: usize,
    /// Per frame, the index of its payload in the feature's image series.
    pub picks: Vec<usize>,
}

/// The spec of every planned feature, from the widths `collected` shows.
pub fn feature_specs(
    plan: &LogPlan,
    collected: &Collected,
) -> Result<Vec<FeatureSpec>, FeatureError> {
    let mut specs: Vec<FeatureSpec> = Vec::new();
    for feature in &plan.features {
        let spec = match &feature.source {
            FeatureSource::Vector(sources) => {
                let mut dim = 0;
                for source in sources {
                    let series = &collected.vectors[source.slot];
                    if series.times.is_empty() {
                        return Err(no_messages(feature, &source.topic, collected));
                    }
                    dim += match &source.dims {
                        Some(dims) => {
                            if let Some(bad) = dims.iter().find(|&&d| d >= series.width) {
                                return Err(FeatureError::DimOutOfRange {
                                    feature: feature.name.clone(),
                                    dim: *bad,
                                    topic: source.topic.clone(),
                                    width: series.width,
                                });
                            }
                            dims.len()
                        }
                        None => series.width,
                    };
                }
                if let Some(names) = &feature.names {
                    if names.len() != dim {
                        return Err(FeatureError::Names {
                            feature: feature.name.clone(),
                            names: names.len(),
                            dims: dim,
                        });
                    }
                }
                FeatureSpec::vector(&feature.name, dim, feature.names.clone())
            }
            FeatureSource::Image {
                topic,
                height,
                width,
                slot,
                ..
            } => {
                if collected.images[*slot].times.is_empty() {
                    return Err(no_messages(feature, topic, collected));
                }
                FeatureSpec::image(&feature.name, *height, *width, 3)
            }
            FeatureSource::NextState(state) => {
                let dim = plan
                    .features
                    .iter()
                    .position(|f| f.name == *state)
                    .and_then(|i| specs.get(i).map(|s| s.vector_dim()))
                    .flatten();
                let dim = match dim {
                    Some(dim) => dim,
                    // The state comes later in name order: compute its width on its own.
                    None => {
                        let state_feature = plan.features.iter().find(|f| f.name == *state);
                        let plan_one = LogPlan {
                            features: state_feature.into_iter().cloned().collect(),
                            ..plan.clone()
                        };
                        feature_specs(&plan_one, collected)?[0]
                            .vector_dim()
                            .unwrap_or(0)
                    }
                };
                FeatureSpec::vector(&feature.name, dim, feature.names.clone())
            }
        };
        specs.push(spec);
    }
    Ok(specs)
}

fn no_messages(feature: &LogFeature, topic: &str, collected: &Collected) -> FeatureError {
    match collected.topics.get(topic) {
        None => FeatureError::TopicMissing {
            feature: feature.name.clone(),
            topic: topic.to_string(),
            topics: collected.topics.keys().cloned().collect(),
        },
        Some(counts) => FeatureError::Undecoded {
            feature: feature.name.clone(),
            topic: topic.to_string(),
            messages: counts.messages,
            skipped: counts.skipped.clone(),
        },
    }
}

/// Time windows of the file, as `[start, end]` inclusive.
fn windows(collected: &Collected, config: &Config, report: &mut SyncReport) -> Vec<(i64, i64)> {
    match config.episodes.split {
        EpisodeSplit::File => vec![(i64::MIN, i64::MAX)],
        EpisodeSplit::Gap => {
            let gap = (config.episodes.gap * 1e9) as i64;
            let mut out: Vec<(i64, i64)> = Vec::new();
            for &t in &collected.activity {
                match out.last_mut() {
                    Some((_, end)) if t.saturating_sub(*end) <= gap => *end = t,
                    _ => out.push((t, t)),
                }
            }
            out
        }
        EpisodeSplit::Marker => {
            let markers = &collected.markers;
            if let Some(first) = markers.first() {
                let before = collected.activity.partition_point(|t| t < first);
                if before > 0 {
                    report
                        .skipped
                        .push(format!("{before} messages before the first marker"));
                }
            } else {
                report
                    .skipped
                    .push("no message on the marker topic: no episode".into());
            }
            markers
                .iter()
                .enumerate()
                .map(|(i, &m)| (m, markers.get(i + 1).map_or(i64::MAX, |n| n - 1)))
                .collect()
        }
    }
}

fn window_of(times: &[i64], (start, end): (i64, i64)) -> Range<usize> {
    times.partition_point(|&t| t < start)..times.partition_point(|&t| t <= end)
}

fn sub_series(series: &Series, rows: Range<usize>) -> Series {
    Series {
        times: series.times[rows.clone()].to_vec(),
        values: series.values[rows.start * series.width..rows.end * series.width].to_vec(),
        width: series.width,
        quaternions: series.quaternions.clone(),
    }
}

/// A feature sampled on one window's ticks.
enum Sampled {
    Vector(Vec<Vec<f64>>),
    Image(Vec<usize>),
    NextState,
}

/// One window's frame times.
struct FrameTimes {
    ticks: Vec<i64>,
    /// Per tick: `sync.reference` had no message near it.
    missing: Vec<bool>,
}

/// The frame times of the window whose mapped topics overlap in `[t0, t_end]`: at the reference
/// feature's messages with `sync.reference`, else a fixed grid at `fps` starting at `t0` or at the
/// least stale phase. Err: the number of frames, when more than one episode may have.
fn frame_times(
    plan: &LogPlan,
    config: &Config,
    vectors: &[Series],
    images: &[(Range<usize>, &ImageSeries)],
    (t0, t_end): (i64, i64),
    fps: u32,
) -> Result<FrameTimes, u128> {
    // Each feature's sample times in the window, with its method.
    let times_of = |feature: &LogFeature| -> Vec<&[i64]> {
        match &feature.source {
            FeatureSource::Vector(sources) => sources
                .iter()
                .map(|s| vectors[s.slot].times.as_slice())
                .collect(),
            FeatureSource::Image { slot, .. } => {
                let (rows, series) = &images[*slot];
                vec![&series.times[rows.clone()]]
            }
            FeatureSource::NextState(_) => Vec::new(),
        }
    };
    if let Some(reference) = plan.reference {
        let times = times_of(&plan.features[reference]);
        let frames = reference_ticks(times.first().copied().unwrap_or(&[]), t0, t_end, fps)?;
        return Ok(FrameTimes {
            ticks: frames.ticks,
            missing: frames.missing,
        });
    }
    let start = match config.sync.phase {
        GridPhase::Start => t0,
        GridPhase::LeastStale => {
            let sources: Vec<(&[i64], SyncMethod)> = plan
                .features
                .iter()
                .flat_map(|f| times_of(f).into_iter().map(|t| (t, f.method)))
                .collect();
            t0.saturating_add(least_stale_phase(&sources, t0, t_end, fps))
        }
    };
    let ticks = grid(start, t_end, fps)?;
    Ok(FrameTimes {
        missing: vec![false; ticks.len()],
        ticks,
    })
}

/// Cuts `collected` into episodes.
pub fn build(
    plan: &LogPlan,
    collected: &Collected,
    config: &Config,
    fps: u32,
    specs: &[FeatureSpec],
) -> Result<(Vec<LogEpisode>, SyncReport), FeatureError> {
    let mut report = SyncReport::default();
    let mut episodes = Vec::new();
    let mut tallies: Vec<StalenessTally> = Vec::new();
    let mut tick_base = 0;
    for window in windows(collected, config, &mut report) {
        report.windows += 1;
        // Each source's samples inside the window.
        let vectors: Vec<Series> = collected
            .vectors
            .iter()
            .map(|s| sub_series(s, window_of(&s.times, window)))
            .collect();
        let images: Vec<(Range<usize>, &ImageSeries)> = collected
            .images
            .iter()
            .map(|s| (window_of(&s.times, window), s))
            .collect();
        let mut firsts = Vec::new();
        let mut lasts = Vec::new();
        for s in &vectors {
            firsts.push(s.times.first().copied());
            lasts.push(s.times.last().copied());
        }
        for (rows, s) in &images {
            firsts.push(s.times[rows.clone()].first().copied());
            lasts.push(s.times[rows.clone()].last().copied());
        }
        let (Some(t0), Some(t_end)) = (
            firsts
                .iter()
                .copied()
                .collect::<Option<Vec<_>>>()
                .and_then(|v| v.into_iter().max()),
            lasts
                .iter()
                .copied()
                .collect::<Option<Vec<_>>>()
                .and_then(|v| v.into_iter().min()),
        ) else {
            report.skipped.push(format!(
                "window {}: a mapped topic has no message in it",
                report.windows - 1
            ));
            continue;
        };
        if t0 > t_end {
            report.skipped.push(format!(
                "window {}: the topics do not overlap in time",
                report.windows - 1
            ));
            continue;
        }
        let frames = match frame_times(plan, config, &vectors, &images, (t0, t_end), fps) {
            Ok(frames) => frames,
            Err(frames) => {
                report.skipped.push(format!(
                    "window {}: {frames} frames at {fps} fps ({:.0} s), more than the {} one episode may have (a damaged time stamp?)",
                    report.windows - 1,
                    (i128::from(t_end) - i128::from(t0)) as f64 * 1e-9,
                    MAX_FRAMES
                ));
                continue;
            }
        };
        let FrameTimes { ticks, missing } = frames;
        report.ticks += ticks.len();
        report.missing_reference_ticks += missing.iter().filter(|m| **m).count();
        let mut stale = missing;
        let mut ages: Vec<(usize, usize, Vec<Option<i64>>)> = Vec::new();
        let sampled: Vec<Sampled> = plan
            .features
            .iter()
            .enumerate()
            .map(|(f, feature)| match &feature.source {
                FeatureSource::Vector(sources) => Sampled::Vector(
                    sources
                        .iter()
                        .enumerate()
                        .map(|(s, source)| {
                            let synced = sample(&vectors[source.slot], &ticks, feature.method);
                            ages.push((f, s, synced.staleness));
                            synced.values
                        })
                        .collect(),
                ),
                FeatureSource::Image { slot, .. } => {
                    let (rows, series) = &images[*slot];
                    let picks = sample_indices(&series.times[rows.clone()], &ticks, feature.method);
                    ages.push((f, 0, picks.iter().map(|p| p.map(|(_, a)| a)).collect()));
                    Sampled::Image(
                        picks
                            .iter()
                            .map(|p| p.map_or(0, |(i, _)| rows.start + i))
                            .collect(),
                    )
                }
                FeatureSource::NextState(_) => Sampled::NextState,
            })
            .collect();
        for (f, _, tick_ages) in &ages {
            let limit = plan.features[*f].max_staleness_ns;
            for (flag, age) in stale.iter_mut().zip(tick_ages) {
                match (age, limit) {
                    (None, _) => *flag = true,
                    (Some(a), Some(limit)) if *a > limit => *flag = true,
                    _ => {}
                }
            }
        }
        report.stale_ticks += stale.iter().filter(|s| **s).count();
        let runs: Vec<Vec<usize>> = match config.sync.on_stale {
            OnStale::Drop => vec![(0..ticks.len()).filter(|&i| !stale[i]).collect()],
            OnStale::Split => {
                let mut runs: Vec<Vec<usize>> = vec![Vec::new()];
                for (i, s) in stale.iter().enumerate() {
                    match (s, runs.last_mut()) {
                        (false, Some(run)) => run.push(i),
                        (true, Some(run)) if !run.is_empty() => runs.push(Vec::new()),
                        _ => {}
                    }
                }
                runs
            }
        };
        for (f, s, tick_ages) in &ages {
            let feature = &plan.features[*f];
            let topic = match &feature.source {
                FeatureSource::Vector(sources) => sources[*s].topic.as_str(),
                FeatureSource::Image { topic, .. } => topic.as_str(),
                FeatureSource::NextState(_) => "",
            };
            let at = match tallies
                .iter()
                .position(|t| t.feature == feature.name && t.topic == topic)
            {
                Some(at) => at,
                None => {
                    tallies.push(StalenessTally {
                        feature: feature.name.clone(),
                        topic: topic.to_string(),
                        method: feature.method,
                        ages: Vec::new(),
                    });
                    tallies.len() - 1
                }
            };
            tallies[at]
                .ages
                .extend(runs.iter().flatten().filter_map(|&i| tick_ages[i]));
        }
        for run in runs {
            match episode_of(plan, collected, config, specs, &sampled, &run, &mut report)? {
                Some(mut episode) => {
                    episode.ticks = tick_base + episode.ticks.start..tick_base + episode.ticks.end;
                    episodes.push(episode);
                }
                None => continue,
            }
        }
        tick_base += ticks.len();
    }
    let half_period = period_ns(fps) / 2;
    for tally in tallies {
        let staleness = tally.summary(half_period);
        if staleness.late_share >= LATE_SHARE_WARNING {
            report.warnings.push(staleness.late_warning(half_period));
        }
        report.staleness.push(staleness);
    }
    Ok((episodes, report))
}

/// The rows of one run of kept ticks as an episode (or `None` if too short).
fn episode_of(
    plan: &LogPlan,
    collected: &Collected,
    config: &Config,
    specs: &[FeatureSpec],
    sampled: &[Sampled],
    run: &[usize],
    report: &mut SyncReport,
) -> Result<Option<LogEpisode>, FeatureError> {
    let derived = plan
        .features
        .iter()
        .any(|f| matches!(f.source, FeatureSource::NextState(_)));
    // With a next-state feature the last frame has no action.
    let frames: &[usize] = if derived && !run.is_empty() {
        &run[..run.len() - 1]
    } else {
        run
    };
    // A vector feature's values at `ticks`: each source's row, narrowed to its dims, concatenated.
    let vector_rows = |parts: &[Vec<f64>], sources: &[VectorSource], ticks: &[usize]| {
        let mut out = Vec::new();
        for &tick in ticks {
            for (values, source) in parts.iter().zip(sources) {
                let width = collected.vectors[source.slot].width;
                let row = &values[tick * width..(tick + 1) * width];
                match &source.dims {
                    Some(dims) => out.extend(dims.iter().map(|&d| row[d] as f32)),
                    None => out.extend(row.iter().map(|&v| v as f32)),
                }
            }
        }
        out
    };
    let mut rows = Vec::with_capacity(plan.features.len());
    for feature in &plan.features {
        let vector = |name: &str| {
            let at = plan.features.iter().position(|g| g.name == name);
            match at.map(|s| (&sampled[s], &plan.features[s].source)) {
                Some((Sampled::Vector(parts), FeatureSource::Vector(sources))) => {
                    Ok((parts, sources))
                }
                _ => Err(FeatureError::NotVector(name.to_string())),
            }
        };
        rows.push(match &feature.source {
            FeatureSource::Vector(_) => {
                let (parts, sources) = vector(&feature.name)?;
                Some(vector_rows(parts, sources, frames))
            }
            FeatureSource::NextState(state) => {
                let (parts, sources) = vector(state)?;
                Some(vector_rows(parts, sources, &run[1.min(run.len())..]))
            }
            FeatureSource::Image { .. } => None,
        });
    }
    let mut range = 0..frames.len();
    if let Some(idle) = &config.episodes.trim_idle {
        if let Some(f) = plan.features.iter().position(|g| g.name == *idle) {
            let dim = specs[f].vector_dim().unwrap_or(0);
            if let (Some(values), true) = (&rows[f], dim > 0) {
                range = active_range(values, dim, config.episodes.idle_tolerance);
                report.trimmed_frames += frames.len() - range.len();
            }
        }
    }
    if range.len() < config.episodes.min_frames.max(1) {
        report.skipped.push(format!(
            "a run of {} frames is shorter than episodes.min_frames = {}",
            range.len(),
            config.episodes.min_frames
        ));
        return Ok(None);
    }
    let frames = &frames[range.clone()];
    let mut pending = Vec::new();
    let columns = (0..plan.features.len())
        .map(|f| match &sampled[f] {
            Sampled::Image(picks) => {
                pending.push(PendingImages {
                    column: f,
                    picks: frames.iter().map(|&tick| picks[tick]).collect(),
                });
                Column::Image(Vec::new())
            }
            _ => {
                let dim = specs[f].vector_dim().unwrap_or(0);
                let values = rows[f].as_ref().map_or(&[][..], |v| v.as_slice());
                Column::Vector(values[range.start * dim..range.end * dim].to_vec())
            }
        })
        .collect();
    Ok(Some(LogEpisode {
        length: frames.len(),
        columns,
        pending,
        ticks: frames[0]..frames[frames.len() - 1] + 1,
    }))
}

/// The frames from the last idle one at the start to the first idle one at the end: a frame is idle
/// while no dim moves by more than `tolerance` from the frame before.
fn active_range(values: &[f32], dim: usize, tolerance: f64) -> Range<usize> {
    let frames = values.len() / dim;
    let moves = |i: usize| {
        (0..dim)
            .any(|d| f64::from((values[i * dim + d] - values[(i - 1) * dim + d]).abs()) > tolerance)
    };
    let Some(first_move) = (1..frames).find(|&i| moves(i)) else {
        return 0..frames.min(1);
    };
    let last_move = (1..frames).rev().find(|&i| moves(i)).unwrap_or(first_move);
    first_move - 1..last_move + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idle_frames_are_trimmed_at_both_ends() {
        let values = [0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 2.0];
        assert_eq!(active_range(&values, 1, 1e-6), 2..5);
        assert_eq!(active_range(&[5.0, 5.0, 5.0], 1, 1e-6), 0..1);
    }
}
