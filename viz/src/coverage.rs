//! `viz coverage`: every episode's path in one view colored by its mode (k-means over the paths
//! resampled to a fixed length), a density image of the path dims, and a text summary.

use dpdata_modes::episodes::{shares_of, EpisodeModes, MODES_PARQUET};
use dpdata_modes::kmeans::{cluster, resample, Modes};
use rerun::blueprint::{
    BarChartView, ContainerLike, Horizontal, Spatial2DView, Spatial3DView, TextDocumentView,
    Vertical,
};
use rerun::RecordingStream;

use crate::entity::path;
use crate::palette::{heat, mode_color};
use crate::progress::Progress;
use crate::source::VizDataset;
use crate::{Error, Result};
use dpdata_schemas::path_spec::ResolvedPath;

/// A mode with a smaller share of the episodes is reported as under-covered.
pub const UNDER_COVERED_SHARE: f64 = 0.2;

/// How coverage is computed.
#[derive(Debug, Clone, PartialEq)]
pub struct CoverageOptions {
    /// Largest number of modes looked for.
    pub max_modes: usize,
    /// Seed of the k-means initialization.
    pub seed: u64,
    /// Cells per side of the density image.
    pub grid: usize,
    /// Points each path is resampled to before clustering.
    pub resample: usize,
}

impl Default for CoverageOptions {
    fn default() -> Self {
        CoverageOptions {
            max_modes: 4,
            seed: 0,
            grid: 64,
            resample: 32,
        }
    }
}

/// One mode of the demonstrations.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CoverageMode {
    /// Its share of the episodes.
    pub share: f64,
    /// Its episodes.
    pub episodes: Vec<usize>,
    /// Its color in the recording.
    pub color: [u8; 3],
    /// Whether its share is under [`UNDER_COVERED_SHARE`].
    pub under_covered: bool,
}

/// What `viz coverage` found and logged.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CoverageSummary {
    /// Episodes in the view.
    pub episodes: usize,
    /// Frames in the density image.
    pub frames: usize,
    /// The path (`FEATURE:DIMS`).
    pub path: String,
    /// Modes, largest first.
    pub modes: Vec<CoverageMode>,
    /// Mean silhouette of the clustering (0 for one mode).
    pub silhouette: f64,
    /// Where the modes come from: the dataset's `dpdata/modes.parquet` (`dpdata modes`), or
    /// `k-means` over the path here.
    pub labelled_by: String,
    /// The density image's extent: `[[x_min, x_max], [y_min, y_max]]` of the first two path dims.
    pub bounds: [[f64; 2]; 2],
    /// For an augmented dataset: its original and augmented episodes and the modes before augmenting.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub augmented: Option<AugmentedCoverage>,
}

/// Original against augmented episodes (from the manifest's lineage).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AugmentedCoverage {
    /// Episodes read from the inputs as they were.
    pub originals: usize,
    /// Episodes made by `dpdata augment`, by kind (`mirror`, `erase`).
    pub by_kind: std::collections::BTreeMap<String, usize>,
    /// Mode shares of the original episodes alone (the same clustering settings), largest first.
    pub shares_before: Vec<f64>,
}

/// A 2-D histogram of points over `bounds` with `grid` x `grid` cells, row-major, rows along y.
pub fn density(points: &[[f64; 2]], bounds: [[f64; 2]; 2], grid: usize) -> Vec<u32> {
    let mut counts = vec![0u32; grid * grid];
    let cell = |v: f64, [lo, hi]: [f64; 2]| {
        let span = (hi - lo).max(f64::MIN_POSITIVE);
        (((v - lo) / span * grid as f64) as usize).min(grid - 1)
    };
    for p in points {
        counts[cell(p[1], bounds[1]) * grid + cell(p[0], bounds[0])] += 1;
    }
    counts
}

/// The bounds of the points, padded by 2 % of each span (a flat span is widened to 1).
fn bounds_of(points: &[[f64; 2]]) -> [[f64; 2]; 2] {
    let mut bounds = [[f64::INFINITY, f64::NEG_INFINITY]; 2];
    for p in points {
        for d in 0..2 {
            bounds[d][0] = bounds[d][0].min(p[d]);
            bounds[d][1] = bounds[d][1].max(p[d]);
        }
    }
    for b in &mut bounds {
        if !b[0].is_finite() {
            *b = [0.0, 1.0];
        }
        let span = b[1] - b[0];
        let pad = if span > 0.0 { 0.02 * span } else { 0.5 };
        *b = [b[0] - pad, b[1] + pad];
    }
    bounds
}

/// Reads every episode's path, clusters the paths and logs the coverage views.
pub fn log_coverage(
    stream: &RecordingStream,
    data: &VizDataset,
    route: &ResolvedPath,
    options: &CoverageOptions,
) -> Result<CoverageSummary> {
    let all = data.episode_indices();
    let mut episodes = Vec::new();
    let mut paths: Vec<Vec<Vec<f32>>> = Vec::new();
    let mut progress = Progress::new("reading paths", data.frames_of(&all));
    data.read(&all, |index, episode| {
        progress.add(episode.length);
        let points = route.points(&episode);
        if !points.is_empty() {
            episodes.push(index);
            paths.push(points);
        }
        Ok(())
    })?;
    progress.finish();
    if paths.is_empty() {
        return Err(Error::invalid(
            data.name(),
            "has no frames to show coverage of",
        ));
    }
    let resampled: Vec<Vec<f64>> = paths
        .iter()
        .map(|p| resample(p, options.resample))
        .collect();
    let saved = EpisodeModes::read(&data.root)?;
    let saved_labels = saved.as_ref().and_then(|s| {
        episodes
            .iter()
            .map(|e| s.mode_of(*e))
            .collect::<Option<Vec<usize>>>()
            .map(|labels| (s, labels))
    });
    let (modes, labelled_by) = match &saved_labels {
        Some((saved, labels)) => (
            Modes {
                count: saved.model.count(),
                shares: shares_of(labels.iter().copied(), saved.model.count()),
                labels: labels.clone(),
                silhouette: saved.model.silhouette,
            },
            MODES_PARQUET.to_string(),
        ),
        None => (
            cluster(&resampled, options.max_modes, options.seed),
            "k-means".to_string(),
        ),
    };
    let flat: Vec<[f64; 2]> = paths
        .iter()
        .flatten()
        .map(|p| [p[0] as f64, p[1] as f64])
        .collect();
    let bounds = bounds_of(&flat);
    let counts = density(&flat, bounds, options.grid);
    let kinds: Vec<String> = episodes
        .iter()
        .map(|e| {
            data.manifest
                .as_ref()
                .and_then(|m| m.lineage(*e))
                .map_or_else(|| "original".to_string(), |l| l.kind.clone())
        })
        .collect();
    let augmented = kinds.iter().any(|k| k != "original").then(|| {
        let originals: Vec<Vec<f64>> = resampled
            .iter()
            .zip(&kinds)
            .filter(|(_, k)| *k == "original")
            .map(|(p, _)| p.clone())
            .collect();
        let mut by_kind = std::collections::BTreeMap::new();
        for kind in kinds.iter().filter(|k| *k != "original") {
            *by_kind.entry(kind.clone()).or_insert(0) += 1;
        }
        let shares_before = match &saved_labels {
            Some((saved, labels)) => shares_of(
                labels
                    .iter()
                    .zip(&kinds)
                    .filter(|(_, k)| *k == "original")
                    .map(|(l, _)| *l),
                saved.model.count(),
            ),
            None => cluster(&originals, options.max_modes, options.seed).shares,
        };
        AugmentedCoverage {
            originals: originals.len(),
            by_kind,
            shares_before,
        }
    });
    let labels: Vec<String> = episodes
        .iter()
        .zip(&kinds)
        .map(|(e, kind)| match kind.as_str() {
            "original" => format!("episode {e}"),
            kind => format!("episode {e} ({kind})"),
        })
        .collect();
    let by_mode: Vec<(u16, [u8; 3])> = modes
        .labels
        .iter()
        .map(|m| (*m as u16, mode_color(*m)))
        .collect();
    log_strips(stream, "paths", route, &labels, &paths, &by_mode)?;
    if let Some(augmented) = &augmented {
        let mut names: Vec<String> = vec!["original".into()];
        names.extend(augmented.by_kind.keys().cloned());
        let by_kind: Vec<(u16, [u8; 3])> = kinds.iter().map(|k| lineage_color(k, &names)).collect();
        log_strips(stream, "lineage", route, &labels, &paths, &by_kind)?;
        log_shares(stream, &augmented.shares_before, &modes.shares)?;
    }
    log_density(stream, &counts, options.grid)?;
    let summary = CoverageSummary {
        episodes: episodes.len(),
        frames: flat.len(),
        path: route.spec.to_string(),
        modes: modes
            .shares
            .iter()
            .enumerate()
            .map(|(m, share)| CoverageMode {
                share: *share,
                episodes: episodes
                    .iter()
                    .zip(&modes.labels)
                    .filter(|(_, l)| **l == m)
                    .map(|(e, _)| *e)
                    .collect(),
                color: mode_color(m),
                under_covered: modes.count > 1 && *share < UNDER_COVERED_SHARE,
            })
            .collect(),
        silhouette: modes.silhouette,
        labelled_by,
        bounds,
        augmented,
    };
    let entity = path(&["coverage", "summary"]);
    stream
        .log_static(
            entity.clone(),
            &rerun::TextDocument::from_markdown(markdown(&summary, data)),
        )
        .map_err(|e| Error::rerun(&entity, e))?;
    Ok(summary)
}

/// Line strips of the paths at `coverage/{name}`, one color and class per path.
fn log_strips(
    stream: &RecordingStream,
    name: &str,
    route: &ResolvedPath,
    labels: &[String],
    paths: &[Vec<Vec<f32>>],
    classes: &[(u16, [u8; 3])],
) -> Result<()> {
    let entity = path(&["coverage", name]);
    let colors: Vec<rerun::Color> = classes
        .iter()
        .map(|(_, [r, g, b])| rerun::Color::from_rgb(*r, *g, *b))
        .collect();
    let class_ids: Vec<u16> = classes.iter().map(|(c, _)| *c).collect();
    let labels = labels.to_vec();
    let result = if route.is_3d() {
        let strips: Vec<Vec<[f32; 3]>> = paths
            .iter()
            .map(|p| p.iter().map(|q| [q[0], q[1], q[2]]).collect())
            .collect();
        stream.log_static(
            entity.clone(),
            &rerun::LineStrips3D::new(strips)
                .with_colors(colors)
                .with_class_ids(class_ids)
                .with_labels(labels)
                .with_show_labels(false),
        )
    } else {
        let strips: Vec<Vec<[f32; 2]>> = paths
            .iter()
            .map(|p| p.iter().map(|q| [q[0], q[1]]).collect())
            .collect();
        stream.log_static(
            entity.clone(),
            &rerun::LineStrips2D::new(strips)
                .with_colors(colors)
                .with_class_ids(class_ids)
                .with_labels(labels)
                .with_show_labels(false),
        )
    };
    result.map_err(|e| Error::rerun(&entity, e))
}

/// The color of a lineage kind: originals grey, each other kind a mode color by its rank.
pub fn lineage_color(kind: &str, kinds: &[String]) -> (u16, [u8; 3]) {
    let rank = kinds.iter().position(|k| k == kind).unwrap_or(0);
    if kind == "original" {
        (rank as u16, LINEAGE_ORIGINAL)
    } else {
        (rank as u16, mode_color(rank))
    }
}

/// Originals in the lineage view.
pub const LINEAGE_ORIGINAL: [u8; 3] = [150, 150, 150];

/// Mode shares before (the originals) and after (every episode) as bar charts.
fn log_shares(stream: &RecordingStream, before: &[f64], after: &[f64]) -> Result<()> {
    for (name, shares) in [("before", before), ("after", after)] {
        let entity = path(&["coverage", "shares", name]);
        stream
            .log_static(entity.clone(), &rerun::BarChart::new(shares))
            .map_err(|e| Error::rerun(&entity, e))?;
    }
    Ok(())
}

/// The density as a heat image (log scale) and its raw counts as a tensor.
fn log_density(stream: &RecordingStream, counts: &[u32], grid: usize) -> Result<()> {
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let rgb: Vec<u8> = counts
        .iter()
        .flat_map(|c| heat((*c as f64).ln_1p() / max.ln_1p()))
        .collect();
    let image = path(&["coverage", "density"]);
    stream
        .log_static(
            image.clone(),
            &rerun::Image::from_rgb24(rgb, [grid as u32, grid as u32]),
        )
        .map_err(|e| Error::rerun(&image, e))?;
    let tensor = path(&["coverage", "counts"]);
    let data = rerun::TensorData::new(
        vec![grid as u64, grid as u64],
        rerun::TensorBuffer::U32(counts.to_vec().into()),
    );
    stream
        .log_static(
            tensor.clone(),
            &rerun::Tensor::new(data).with_dim_names(["y", "x"]),
        )
        .map_err(|e| Error::rerun(&tensor, e))
}

fn markdown(summary: &CoverageSummary, data: &VizDataset) -> String {
    let mut text = format!(
        "# Coverage of {}\n\n{} episodes, {} frames, path `{}`; {} mode{} by {} (silhouette {:.2}).\n\n\
         | mode | color | share | episodes | |\n|---|---|---|---|---|\n",
        data.name(),
        summary.episodes,
        summary.frames,
        summary.path,
        summary.modes.len(),
        if summary.modes.len() == 1 { "" } else { "s" },
        summary.labelled_by,
        summary.silhouette
    );
    for (m, mode) in summary.modes.iter().enumerate() {
        let [r, g, b] = mode.color;
        text.push_str(&format!(
            "| {m} | #{r:02x}{g:02x}{b:02x} | {:.0}% | {} | {} |\n",
            mode.share * 100.0,
            mode.episodes.len(),
            if mode.under_covered {
                "under-covered"
            } else {
                ""
            }
        ));
    }
    if let Some(augmented) = &summary.augmented {
        let kinds: Vec<String> = augmented
            .by_kind
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect();
        let shares = |s: &[f64]| {
            s.iter()
                .map(|v| format!("{:.0}%", v * 100.0))
                .collect::<Vec<_>>()
                .join(" / ")
        };
        let after: Vec<f64> = summary.modes.iter().map(|m| m.share).collect();
        text.push_str(&format!(
            "\n{} original and {} augmented episodes ({}). Mode shares before augmenting (originals \
             alone): {}; after: {}.\n",
            augmented.originals,
            augmented.by_kind.values().sum::<usize>(),
            kinds.join(", "),
            shares(&augmented.shares_before),
            shares(&after)
        ));
    }
    let [[x0, x1], [y0, y1]] = summary.bounds;
    text.push_str(&format!(
        "\nDensity image: x {x0:.3}..{x1:.3} left to right, y {y0:.3}..{y1:.3} top to bottom \
         (log scale; raw counts in `coverage/counts`).\n"
    ));
    text
}

fn paths_view(route: &ResolvedPath, name: &str, origin: &str) -> ContainerLike {
    if route.is_3d() {
        Spatial3DView::new(name).with_origin(origin).into()
    } else {
        Spatial2DView::new(name).with_origin(origin).into()
    }
}

/// The layout: paths by mode and the density side by side; paths by lineage and the mode shares before
/// and after augmenting (empty for a dataset without new episodes); the summary below.
pub fn layout(route: &ResolvedPath) -> ContainerLike {
    let paths = paths_view(route, "paths by mode", "/coverage/paths");
    Vertical::new([
        Horizontal::new([
            paths,
            Spatial2DView::new("density")
                .with_origin("/coverage/density")
                .into(),
        ])
        .into(),
        Horizontal::new([
            paths_view(
                route,
                "paths by lineage (originals grey)",
                "/coverage/lineage",
            ),
            BarChartView::new("mode shares of the originals")
                .with_origin("/coverage/shares/before")
                .into(),
            BarChartView::new("mode shares of every episode")
                .with_origin("/coverage/shares/after")
                .into(),
        ])
        .into(),
        TextDocumentView::new("summary")
            .with_origin("/coverage/summary")
            .into(),
    ])
    .with_name("coverage")
    .into()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn density_counts_every_point_in_its_cell() {
        let points = [[0.0, 0.0], [0.99, 0.0], [0.5, 0.6], [1.0, 1.0]];
        let counts = density(&points, [[0.0, 1.0], [0.0, 1.0]], 2);
        assert_eq!(counts, vec![1, 1, 0, 2]);
        let bounds = bounds_of(&[[1.0, 5.0], [3.0, 5.0]]);
        assert_eq!(bounds, [[0.96, 3.04], [4.5, 5.5]]);
    }
}
