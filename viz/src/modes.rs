//! `viz modes`: at each chosen observation, the sampled action chunks as line strips colored by mode
//! (or, for a run that follows instructions, by the instruction each was sampled under), over the
//! demo's own actions, with the per-step spread as series on the `frame` timeline.

use dpdata_modes::kmeans::Modes;
use rerun::blueprint::{
    ContainerLike, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextDocumentView,
    TimeSeriesView, Vertical,
};
use rerun::RecordingStream;

use crate::demos::timelines;
use crate::entity::{dim_name, path};
use crate::palette::mode_color;
use crate::{Error, Result};

/// The demo's actions drawn under the samples.
const DEMO_COLOR: [u8; 3] = [235, 235, 235];

/// Sampled action chunks at one observation.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledObservation {
    /// Episode index.
    pub episode: usize,
    /// Frame of the current observation.
    pub frame: usize,
    /// The chunks in absolute units, each `horizon * action_dim` values (step-major).
    pub samples: Vec<Vec<f64>>,
    /// Their clustering.
    pub modes: Modes,
    /// Standard deviation over the samples, per step and dim.
    pub spread: Vec<Vec<f64>>,
    /// The demo's own actions at the same steps (`horizon` rows).
    pub demo: Vec<Vec<f64>>,
    /// The instructions the chunks were sampled under, when they were (the strips are then colored
    /// by instruction).
    pub instructions: Option<Instructions>,
}

/// The instructions of a [`SampledObservation`]'s chunks.
#[derive(Debug, Clone, PartialEq)]
pub struct Instructions {
    /// Each instruction, in color order.
    pub names: Vec<String>,
    /// The instruction of each chunk (an index into `names`).
    pub of_sample: Vec<usize>,
}

/// Which action dims are drawn, and how the chunks line up with frames.
#[derive(Debug, Clone, PartialEq)]
pub struct ModesView {
    /// Names of the action dims.
    pub action_names: Vec<String>,
    /// The action dims drawn: two or three; one dim is drawn against the chunk step.
    pub dims: Vec<usize>,
    /// Frames per second of the dataset.
    pub fps: u32,
    /// The frame of chunk step 0 relative to the observation (`1 - To`).
    pub first_step: i64,
}

impl ModesView {
    /// The point of step `step` of a chunk row.
    fn point(&self, step: usize, row: &[f64]) -> Vec<f32> {
        match self.dims.as_slice() {
            [d] => vec![step as f32, row[*d] as f32],
            dims => dims.iter().map(|d| row[*d] as f32).collect(),
        }
    }

    fn is_3d(&self) -> bool {
        self.dims.len() == 3
    }
}

fn strips_archetype(
    view: &ModesView,
    strips: Vec<Vec<Vec<f32>>>,
) -> (Option<rerun::LineStrips2D>, Option<rerun::LineStrips3D>) {
    if view.is_3d() {
        let strips: Vec<Vec<[f32; 3]>> = strips
            .iter()
            .map(|s| s.iter().map(|p| [p[0], p[1], p[2]]).collect())
            .collect();
        (None, Some(rerun::LineStrips3D::new(strips)))
    } else {
        let strips: Vec<Vec<[f32; 2]>> = strips
            .iter()
            .map(|s| s.iter().map(|p| [p[0], p[1]]).collect())
            .collect();
        (Some(rerun::LineStrips2D::new(strips)), None)
    }
}

fn rgb(c: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(c[0], c[1], c[2])
}

/// Logs every observation's samples, demo actions, spread and summary.
pub fn log_modes(
    stream: &RecordingStream,
    view: &ModesView,
    observations: &[SampledObservation],
) -> Result<()> {
    let width = view.action_names.len().max(1);
    for obs in observations {
        let (e, f) = (obs.episode.to_string(), obs.frame.to_string());
        stream.set_time_sequence("frame", obs.frame as i64);
        stream.set_duration_secs("time", obs.frame as f64 / view.fps.max(1) as f64);
        let chunks = path(&["modes", &e, &f, "chunks"]);
        let strips: Vec<Vec<Vec<f32>>> = obs
            .samples
            .iter()
            .map(|s| {
                s.chunks_exact(width)
                    .enumerate()
                    .map(|(k, row)| view.point(k, row))
                    .collect()
            })
            .collect();
        let (groups, labels): (&[usize], Vec<String>) = match &obs.instructions {
            Some(i) => (
                &i.of_sample,
                i.of_sample.iter().map(|g| i.names[*g].clone()).collect(),
            ),
            None => (
                &obs.modes.labels,
                obs.modes
                    .labels
                    .iter()
                    .map(|m| format!("mode {m}"))
                    .collect(),
            ),
        };
        let colors: Vec<rerun::Color> = groups.iter().map(|g| rgb(mode_color(*g))).collect();
        let class_ids: Vec<u16> = groups.iter().map(|g| *g as u16).collect();
        let result = match strips_archetype(view, strips) {
            (Some(s2), _) => stream.log(
                chunks.clone(),
                &s2.with_colors(colors)
                    .with_class_ids(class_ids)
                    .with_labels(labels)
                    .with_show_labels(false),
            ),
            (_, Some(s3)) => stream.log(
                chunks.clone(),
                &s3.with_colors(colors)
                    .with_class_ids(class_ids)
                    .with_labels(labels)
                    .with_show_labels(false),
            ),
            _ => Ok(()),
        };
        result.map_err(|err| Error::rerun(&chunks, err))?;
        let demo = path(&["modes", &e, &f, "demo"]);
        let demo_strip: Vec<Vec<f32>> = obs
            .demo
            .iter()
            .enumerate()
            .map(|(k, row)| view.point(k, row))
            .collect();
        let result = match strips_archetype(view, vec![demo_strip]) {
            (Some(s2), _) => stream.log(
                demo.clone(),
                &s2.with_colors([rgb(DEMO_COLOR)])
                    .with_labels(["demo"])
                    .with_radii([0.5f32]),
            ),
            (_, Some(s3)) => stream.log(
                demo.clone(),
                &s3.with_colors([rgb(DEMO_COLOR)]).with_labels(["demo"]),
            ),
            _ => Ok(()),
        };
        result.map_err(|err| Error::rerun(&demo, err))?;
        let summary = path(&["modes", &e, &f, "summary"]);
        stream
            .log(
                summary.clone(),
                &rerun::TextDocument::from_markdown(markdown(obs)),
            )
            .map_err(|err| Error::rerun(&summary, err))?;
        let count = path(&["modes", &e, "mode_count"]);
        stream
            .log(
                count.clone(),
                &rerun::Scalars::single(obs.modes.count as f64),
            )
            .map_err(|err| Error::rerun(&count, err))?;
        log_spread(stream, view, obs, &e, &f)?;
    }
    stream.reset_time();
    Ok(())
}

/// The spread of each action dim, one series per dim over the frames the chunk steps predict.
fn log_spread(
    stream: &RecordingStream,
    view: &ModesView,
    obs: &SampledObservation,
    e: &str,
    f: &str,
) -> Result<()> {
    let first = obs.frame as i64 + view.first_step;
    for d in 0..view.action_names.len() {
        let name = dim_name(Some(&view.action_names), d);
        let entity = path(&["modes", e, f, "spread", &name]);
        let values: Vec<f64> = obs.spread.iter().map(|s| s[d]).collect();
        stream
            .log_static(
                entity.clone(),
                &rerun::SeriesLines::new().with_names([format!("std {name}")]),
            )
            .map_err(|err| Error::rerun(&entity, err))?;
        let columns = rerun::Scalars::new(values)
            .columns_of_unit_batches()
            .map_err(|err| Error::rerun(&entity, err))?;
        stream
            .send_columns(
                entity.clone(),
                timelines(obs.spread.len(), view.fps, first),
                columns,
            )
            .map_err(|err| Error::rerun(&entity, err))?;
    }
    Ok(())
}

fn markdown(obs: &SampledObservation) -> String {
    let mut text = format!(
        "# Episode {} frame {}\n\n{} sampled chunks, {} mode{} (silhouette {:.2}).\n\n\
         | mode | color | share | samples |\n|---|---|---|---|\n",
        obs.episode,
        obs.frame,
        obs.samples.len(),
        obs.modes.count,
        if obs.modes.count == 1 { "" } else { "s" },
        obs.modes.silhouette
    );
    for (m, share) in obs.modes.shares.iter().enumerate() {
        let [r, g, b] = mode_color(m);
        let members = obs.modes.labels.iter().filter(|l| **l == m).count();
        text.push_str(&format!(
            "| {m} | #{r:02x}{g:02x}{b:02x} | {:.0}% | {members} |\n",
            share * 100.0
        ));
    }
    if let Some(instructions) = &obs.instructions {
        text.push_str(
            "\nThe strips are colored by instruction:\n\n| instruction | color | samples | by mode |\n|---|---|---|---|\n",
        );
        for (g, name) in instructions.names.iter().enumerate() {
            let [r, gr, b] = mode_color(g);
            let mine: Vec<usize> = instructions
                .of_sample
                .iter()
                .zip(&obs.modes.labels)
                .filter(|(i, _)| **i == g)
                .map(|(_, m)| *m)
                .collect();
            let by_mode: Vec<String> = (0..obs.modes.count)
                .map(|m| mine.iter().filter(|l| **l == m).count().to_string())
                .collect();
            text.push_str(&format!(
                "| {name} | #{r:02x}{gr:02x}{b:02x} | {} | {} |\n",
                mine.len(),
                by_mode.join(" / ")
            ));
        }
    }
    text.push_str("\nThe light strip is the demo's own actions over the same steps.\n");
    text
}

/// The layout: a tab per observation with the chunks, the spread and the summary.
pub fn layout(view: &ModesView, observations: &[SampledObservation]) -> ContainerLike {
    let tabs: Vec<ContainerLike> = observations
        .iter()
        .map(|obs| {
            let base = path(&["modes", &obs.episode.to_string(), &obs.frame.to_string()]);
            let chunks: ContainerLike = if view.is_3d() {
                Spatial3DView::new("sampled chunks")
                    .with_origin(base.clone())
                    .into()
            } else {
                Spatial2DView::new("sampled chunks")
                    .with_origin(base.clone())
                    .with_contents(["+ $origin/chunks", "+ $origin/demo"])
                    .into()
            };
            Horizontal::new([
                chunks,
                Vertical::new([
                    TimeSeriesView::new("spread per step")
                        .with_origin(base.join(&path(&["spread"])))
                        .into(),
                    TextDocumentView::new("modes")
                        .with_origin(base.join(&path(&["summary"])))
                        .into(),
                ])
                .into(),
            ])
            .with_name(format!("episode {} frame {}", obs.episode, obs.frame))
            .into()
        })
        .collect();
    Tabs::new(tabs).with_name("modes").into()
}
