//! `viz demos`: every chosen episode on the `frame` and `time` timelines: each vector dim as a scalar
//! series, every camera frame once, the path of the chosen dims, and the episode's metadata.

use dpdata_schemas::{Column, Episode, FeatureShape};
use rerun::blueprint::{
    ContainerLike, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextDocumentView,
    TimeSeriesView, Vertical,
};
use rerun::{RecordingStream, TimeColumn};

use crate::entity::{dim_name, path, short_name};
use crate::progress::Progress;
use crate::source::VizDataset;
use crate::{Error, Result};
use dpdata_schemas::path_spec::ResolvedPath;

/// Episodes that get their own tab in the layout; the rest are in the recording, one entity tree each.
pub const MAX_TABS: usize = 8;

/// What `viz demos` logged.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct DemosSummary {
    /// Episodes logged.
    pub episodes: usize,
    /// Frames logged.
    pub frames: usize,
    /// Camera frames logged.
    pub images: usize,
}

/// The `frame` and `time` (seconds since the episode start) index columns of `length` frames.
pub fn timelines(length: usize, fps: u32, first: i64) -> [TimeColumn; 2] {
    let frames = first..first + length as i64;
    [
        TimeColumn::new_sequence("frame", frames.clone()),
        TimeColumn::new_duration_secs("time", frames.map(|f| f as f64 / fps.max(1) as f64)),
    ]
}

/// Logs the episodes in `episodes` (read in index order) with progress on stderr.
pub fn log_demos(
    stream: &RecordingStream,
    data: &VizDataset,
    episodes: &[usize],
    route: Option<&ResolvedPath>,
) -> Result<DemosSummary> {
    let mut summary = DemosSummary {
        episodes: 0,
        frames: 0,
        images: 0,
    };
    let mut progress = Progress::new("logging demos", data.frames_of(episodes));
    data.read(episodes, |index, episode| {
        let length = episode.length;
        summary.images += log_episode(stream, data, index, episode, route)?;
        summary.episodes += 1;
        summary.frames += length;
        progress.add(length);
        Ok(())
    })?;
    progress.finish();
    Ok(summary)
}

/// Logs one episode (its camera frames are moved into the log, not copied); returns the number of
/// camera frames.
fn log_episode(
    stream: &RecordingStream,
    data: &VizDataset,
    index: usize,
    episode: Episode,
    route: Option<&ResolvedPath>,
) -> Result<usize> {
    let spec = &data.lerobot.spec;
    let id = index.to_string();
    let info = path(&["episodes", &id, "info"]);
    stream
        .log_static(
            info.clone(),
            &rerun::TextDocument::from_markdown(episode_markdown(data, index, &episode)),
        )
        .map_err(|e| Error::rerun(&info, e))?;
    if let Some(route) = route {
        log_path(stream, &id, &episode, route, spec.fps)?;
    }
    let length = episode.length;
    let mut images = 0;
    for (feature, column) in spec.features.iter().zip(episode.columns) {
        match (&feature.shape, column) {
            (FeatureShape::Vector { dim }, Column::Vector(values)) => {
                let dim = *dim;
                for d in 0..dim {
                    let name = dim_name(feature.names.as_deref(), d);
                    let entity = path(&["episodes", &id, short_name(&feature.name), &name]);
                    let series: Vec<f64> = values
                        .iter()
                        .skip(d)
                        .step_by(dim)
                        .map(|v| *v as f64)
                        .collect();
                    stream
                        .log_static(
                            entity.clone(),
                            &rerun::SeriesLines::new().with_names([name]),
                        )
                        .map_err(|e| Error::rerun(&entity, e))?;
                    let columns = rerun::Scalars::new(series)
                        .columns_of_unit_batches()
                        .map_err(|e| Error::rerun(&entity, e))?;
                    stream
                        .send_columns(entity.clone(), timelines(length, spec.fps, 0), columns)
                        .map_err(|e| Error::rerun(&entity, e))?;
                }
            }
            (FeatureShape::Image { .. }, Column::Image(frames)) => {
                let entity = path(&["episodes", &id, "images", short_name(&feature.name)]);
                images += frames.len();
                let media_types: Vec<rerun::MediaType> = frames
                    .iter()
                    .map(|f| match dpdata_media::images::is_jpeg(f) {
                        true => rerun::MediaType::jpeg(),
                        false => rerun::MediaType::png(),
                    })
                    .collect();
                let columns = rerun::EncodedImage::update_fields()
                    .with_many_blob(frames)
                    .with_many_media_type(media_types)
                    .columns_of_unit_batches()
                    .map_err(|e| Error::rerun(&entity, e))?;
                stream
                    .send_columns(entity.clone(), timelines(length, spec.fps, 0), columns)
                    .map_err(|e| Error::rerun(&entity, e))?;
            }
            _ => {}
        }
    }
    Ok(images)
}

/// The whole path as a static line strip, and the current position on the timelines.
fn log_path(
    stream: &RecordingStream,
    id: &str,
    episode: &Episode,
    route: &ResolvedPath,
    fps: u32,
) -> Result<()> {
    let points = route.points(episode);
    let strip = path(&["episodes", id, "path"]);
    let position = path(&["episodes", id, "path", "position"]);
    let result = if route.is_3d() {
        let xyz: Vec<[f32; 3]> = points.iter().map(|p| [p[0], p[1], p[2]]).collect();
        stream
            .log_static(strip.clone(), &rerun::LineStrips3D::new([xyz.clone()]))
            .and_then(|()| {
                let columns = rerun::Points3D::new(xyz).columns_of_unit_batches()?;
                stream.send_columns(position.clone(), timelines(episode.length, fps, 0), columns)
            })
    } else {
        let xy: Vec<[f32; 2]> = points.iter().map(|p| [p[0], p[1]]).collect();
        stream
            .log_static(strip.clone(), &rerun::LineStrips2D::new([xy.clone()]))
            .and_then(|()| {
                let columns = rerun::Points2D::new(xy).columns_of_unit_batches()?;
                stream.send_columns(position.clone(), timelines(episode.length, fps, 0), columns)
            })
    };
    result.map_err(|e| Error::rerun(&strip, e))
}

/// The episode's metadata as markdown: task, length, lineage, origin and features.
fn episode_markdown(data: &VizDataset, index: usize, episode: &Episode) -> String {
    let fps = data.lerobot.spec.fps.max(1);
    let mut text = format!(
        "# Episode {index}\n\n- task: {}\n- length: {} frames ({:.1} s at {fps} fps)\n",
        if episode.task.is_empty() {
            "(none)"
        } else {
            &episode.task
        },
        episode.length,
        episode.length as f64 / fps as f64
    );
    if let Some(manifest) = &data.manifest {
        if let Some(lineage) = manifest.lineage(index) {
            text.push_str(&format!(
                "- lineage: {}{}{}\n",
                lineage.kind,
                lineage
                    .parent
                    .map_or(String::new(), |p| format!(" of episode {p}")),
                match lineage.validated {
                    Some(true) => " (validated)",
                    Some(false) => " (failed validation)",
                    None => " (not validated)",
                }
            ));
            if let Some(params) = &lineage.params {
                text.push_str(&format!("- parameters: `{params}`\n"));
            }
        }
        if let Some(entry) = manifest.episodes.iter().find(|e| e.episode_index == index) {
            let input = manifest
                .inputs
                .get(entry.origin.input)
                .map_or("?", |i| i.path.as_str());
            text.push_str(&format!(
                "- origin: `{input}`, episode {}, frames {}..{}\n",
                entry.origin.source_episode, entry.origin.from_frame, entry.origin.to_frame
            ));
        }
    }
    text.push_str("\n| feature | shape |\n|---|---|\n");
    for feature in &data.lerobot.spec.features {
        let shape = match &feature.shape {
            FeatureShape::Vector { dim } => format!("{dim} values"),
            FeatureShape::Image {
                height,
                width,
                channels,
            } => format!("{height}x{width}x{channels} image"),
        };
        text.push_str(&format!("| `{}` | {shape} |\n", feature.name));
    }
    text
}

/// The layout: a tab per episode (the first [`MAX_TABS`]) with its cameras, path, one plot per vector
/// feature and its metadata.
pub fn layout(
    data: &VizDataset,
    episodes: &[usize],
    route: Option<&ResolvedPath>,
) -> ContainerLike {
    let spec = &data.lerobot.spec;
    let tabs: Vec<ContainerLike> = episodes
        .iter()
        .take(MAX_TABS)
        .map(|index| {
            let id = index.to_string();
            let base = format!("/episodes/{id}");
            let mut left: Vec<ContainerLike> = spec
                .features
                .iter()
                .filter(|f| f.vector_dim().is_none())
                .map(|f| {
                    let camera = short_name(&f.name);
                    Spatial2DView::new(camera)
                        .with_origin(path(&["episodes", &id, "images", camera]))
                        .into()
                })
                .collect();
            if let Some(route) = route {
                let origin = path(&["episodes", &id, "path"]);
                left.push(if route.is_3d() {
                    Spatial3DView::new("path").with_origin(origin).into()
                } else {
                    Spatial2DView::new("path").with_origin(origin).into()
                });
            }
            let mut right: Vec<ContainerLike> = spec
                .features
                .iter()
                .filter(|f| f.vector_dim().is_some())
                .map(|f| {
                    let short = short_name(&f.name);
                    TimeSeriesView::new(short)
                        .with_origin(path(&["episodes", &id, short]))
                        .into()
                })
                .collect();
            right.push(
                TextDocumentView::new("info")
                    .with_origin(format!("{base}/info"))
                    .into(),
            );
            Horizontal::new([Vertical::new(left).into(), Vertical::new(right).into()])
                .with_name(format!("episode {id}"))
                .into()
        })
        .collect();
    Tabs::new(tabs).with_name("demos").into()
}
