//! The frames of a file's image columns, encoded once its episodes are cut. Payloads a read held
//! are encoded as they are; otherwise the file is read again and the camera messages the frames use
//! are decoded, resized and encoded a batch at a time on every core. Each encoded frame goes to a
//! spill file as it is made, so memory holds one batch of payloads and a place per frame, never the
//! file's camera messages nor its encoded frames.

use std::collections::BTreeMap;
use std::path::Path;

use dpdata_media::images::{Frame, FrameFormat};
use dpdata_schemas::frames::{FrameRef, FrameSpill};
use rayon::prelude::*;

use super::collect::{Collected, PayloadAt};
use super::episodes::LogEpisode;
use super::plan::{FeatureSource, LogPlan};
use crate::error::FeatureError;
use crate::message::image::ImagePayload;
use crate::{Error, Result};

/// Camera messages decoded and encoded together (a few per core, a few MB of payloads).
const BATCH: usize = 32;

/// Where one encoded frame goes: (episode, column, frame).
type Slot = (usize, usize, usize);

/// One episode's image columns once encoded: each column (its plan index) with the spill-file
/// place of each of its frames.
pub type SpilledImages = Vec<(usize, Vec<FrameRef>)>;

/// What an image feature stores: its name (for errors), size and format.
#[derive(Clone, Copy)]
struct Target<'a> {
    name: &'a str,
    height: u32,
    width: u32,
    format: FrameFormat,
}

/// A payload a frame uses: held by the read, or at a (place, time) of the re-read.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Source {
    Held { slot: usize, pick: usize },
    Message { place: u64, time: i64 },
}

/// One frame to encode for one feature, and every place it goes (a frame that a slower camera
/// repeats goes to several).
struct Job<'a> {
    target: Target<'a>,
    to: Vec<Slot>,
}

/// Encodes every pending image column of `episodes` (cut from the file at `path`) into `spill`;
/// gives, per episode, each such column (its plan index) with the place of each frame. `reread`
/// reads the file again for the camera messages at the given (place, time)s, in ascending order of
/// place, and hands each payload on with its index in that list.
pub fn encode(
    path: &Path,
    plan: &LogPlan,
    collected: &Collected,
    episodes: &mut [LogEpisode],
    spill: &mut FrameSpill,
    reread: impl FnOnce(&[(u64, i64)], &mut dyn FnMut(usize, ImagePayload) -> Result<()>) -> Result<()>,
) -> Result<Vec<SpilledImages>> {
    let feature_error = |error: FeatureError| Error::Feature {
        path: path.to_path_buf(),
        error,
    };
    // Each distinct (feature, payload) once, with the frames it fills.
    let mut jobs: BTreeMap<(usize, Source), Vec<Slot>> = BTreeMap::new();
    for (e, episode) in episodes.iter().enumerate() {
        for pending in &episode.pending {
            let FeatureSource::Image { slot, .. } = &plan.features[pending.column].source else {
                continue;
            };
            let series = &collected.images[*slot];
            for (frame, &pick) in pending.picks.iter().enumerate() {
                let source = match &series.payloads[pick] {
                    PayloadAt::Held(_) => Source::Held { slot: *slot, pick },
                    PayloadAt::Message(place) => Source::Message {
                        place: *place,
                        time: series.times[pick],
                    },
                };
                let to = jobs.entry((pending.column, source)).or_default();
                to.push((e, pending.column, frame));
            }
        }
    }
    let mut wanted: Vec<(u64, i64)> = jobs
        .keys()
        .filter_map(|(_, source)| match source {
            Source::Message { place, time } => Some((*place, *time)),
            Source::Held { .. } => None,
        })
        .collect();
    wanted.sort_unstable();
    wanted.dedup();
    let mut held: Vec<(&ImagePayload, Job)> = Vec::new();
    let mut by_message: Vec<Vec<Job>> = (0..wanted.len()).map(|_| Vec::new()).collect();
    for ((column, source), to) in jobs {
        let FeatureSource::Image {
            height,
            width,
            format,
            ..
        } = &plan.features[column].source
        else {
            continue;
        };
        let target = Target {
            name: &plan.features[column].name,
            height: *height,
            width: *width,
            format: *format,
        };
        let job = Job { target, to };
        match source {
            Source::Held { slot, pick } => {
                if let PayloadAt::Held(payload) = &collected.images[slot].payloads[pick] {
                    held.push((payload, job));
                }
            }
            Source::Message { place, time } => {
                if let Ok(at) = wanted.binary_search(&(place, time)) {
                    by_message[at].push(job);
                }
            }
        }
    }
    let mut frames: BTreeMap<Slot, FrameRef> = BTreeMap::new();
    for chunk in held.chunks(BATCH) {
        let encoded = chunk
            .par_iter()
            .map(|(payload, job)| store(job.target, payload).map(|bytes| (job, bytes)))
            .collect::<std::result::Result<Vec<_>, FeatureError>>()
            .map_err(feature_error)?;
        place(&mut frames, spill, encoded)?;
    }
    if !wanted.is_empty() {
        let mut batch: Vec<(usize, ImagePayload)> = Vec::with_capacity(BATCH);
        let mut flush = |batch: &mut Vec<(usize, ImagePayload)>,
                         frames: &mut BTreeMap<Slot, FrameRef>|
         -> Result<()> {
            let encoded = batch
                .par_iter()
                .flat_map_iter(|(at, payload)| {
                    by_message[*at]
                        .iter()
                        .map(move |job| store(job.target, payload).map(|bytes| (job, bytes)))
                })
                .collect::<std::result::Result<Vec<_>, FeatureError>>()
                .map_err(feature_error)?;
            place(frames, spill, encoded)?;
            batch.clear();
            Ok(())
        };
        reread(&wanted, &mut |at, payload| {
            batch.push((at, payload));
            if batch.len() == BATCH {
                flush(&mut batch, &mut frames)?;
            }
            Ok(())
        })?;
        flush(&mut batch, &mut frames)?;
    }
    let mut spilled = Vec::with_capacity(episodes.len());
    for (e, episode) in episodes.iter_mut().enumerate() {
        let mut columns = Vec::new();
        for pending in std::mem::take(&mut episode.pending) {
            let places = (0..pending.picks.len())
                .map(|frame| frames.remove(&(e, pending.column, frame)))
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| {
                    Error::input(
                        path,
                        format!(
                            "features.\"{}\": a frame of episode {e} was not read",
                            plan.features[pending.column].name
                        ),
                    )
                })?;
            columns.push((pending.column, places));
        }
        spilled.push(columns);
    }
    Ok(spilled)
}

/// Spills each encoded frame once and gives its place to every frame its job sends it to.
fn place(
    frames: &mut BTreeMap<Slot, FrameRef>,
    spill: &mut FrameSpill,
    encoded: Vec<(&Job, Vec<u8>)>,
) -> Result<()> {
    for (job, bytes) in encoded {
        let at = spill.push(&bytes)?;
        for slot in &job.to {
            frames.insert(*slot, at);
        }
    }
    Ok(())
}

/// One payload as `target` stores it.
fn store(target: Target, payload: &ImagePayload) -> std::result::Result<Vec<u8>, FeatureError> {
    let Target {
        name,
        height,
        width,
        format,
    } = target;
    format.store(payload.compressed(), (width, height, 3), || {
        let pixels = payload
            .to_rgb(height, width)
            .map_err(|error| FeatureError::Image {
                feature: name.to_string(),
                error,
            })?;
        Ok(Frame {
            width,
            height,
            channels: 3,
            pixels,
        })
    })
}
