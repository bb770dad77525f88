//! Camera frames for image-conditioned training ([`CameraFrames`]): every frame of a camera decoded
//! once when the dataset opens (bytes, HWC) and kept by the dataset's global frame index, the index
//! the chunk rows' `obs_index` names for each observed step (padding repeats an edge frame there).
//! A step's batch ([`batch_frames`]) is then crops and draws on the rayon pool, never PNG decoding.

use std::path::Path;

use dpdata_media::images::decode;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::{Column, FeatureShape};
use rayon::prelude::*;

use super::augment::{frame_rng, FrameAugment};
use crate::error::{Error, Result};

/// Every frame of one camera, decoded.
#[derive(Debug, Clone)]
pub struct CameraFrames {
    name: String,
    /// `(height, width, channels)`.
    size: (usize, usize, usize),
    pixels: Vec<u8>,
}

impl CameraFrames {
    /// Decodes every frame of the image features `cameras` of the LeRobot dataset at `dataset`
    /// (PNG or video), in one pass over its episodes.
    pub fn open(dataset: &Path, cameras: &[String]) -> Result<Vec<CameraFrames>> {
        let fail = |reason: String| Error::Dataset {
            path: dataset.to_path_buf(),
            reason,
        };
        let data = LeRobotDataset::open(dataset)?;
        let mut out = Vec::with_capacity(cameras.len());
        let mut columns = Vec::with_capacity(cameras.len());
        for name in cameras {
            let index = data.spec.feature_index(name).ok_or_else(|| {
                fail(format!(
                    "has no camera `{name}` (its image features: {})",
                    image_features(&data).join(", ")
                ))
            })?;
            let FeatureShape::Image {
                height,
                width,
                channels,
            } = data.spec.features[index].shape
            else {
                return Err(fail(format!("feature `{name}` is not an image")));
            };
            let size = (height as usize, width as usize, channels as usize);
            out.push(CameraFrames {
                name: name.clone(),
                size,
                pixels: Vec::new(),
            });
            columns.push(index);
        }
        let mut next = 0usize;
        data.read_episodes(0, |episode| -> Result<()> {
            if episode.origin.from_frame != next {
                return Err(fail(format!(
                    "episode frames start at {} where {next} was expected",
                    episode.origin.from_frame
                )));
            }
            for (camera, column) in out.iter_mut().zip(&columns) {
                let Column::Image(pngs) = &episode.columns[*column] else {
                    return Err(fail(format!("`{}` holds no images", camera.name)));
                };
                let decoded: Vec<Vec<u8>> = pngs
                    .par_iter()
                    .enumerate()
                    .map(|(i, png)| {
                        let context = format!("`{}` frame {}", camera.name, next + i);
                        let frame = decode(png, &context)?;
                        let (h, w, c) = camera.size;
                        if (
                            frame.height as usize,
                            frame.width as usize,
                            frame.channels as usize,
                        ) != (h, w, c)
                        {
                            return Err(fail(format!(
                                "{context} is {}x{}x{}, the feature says {h}x{w}x{c}",
                                frame.height, frame.width, frame.channels
                            )));
                        }
                        Ok(frame.pixels)
                    })
                    .collect::<Result<_>>()?;
                for pixels in decoded {
                    camera.pixels.extend_from_slice(&pixels);
                }
            }
            next += episode.length;
            Ok(())
        })?;
        Ok(out)
    }

    /// The camera's feature name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// `(height, width, channels)` of its frames.
    pub fn size(&self) -> (usize, usize, usize) {
        self.size
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        let (h, w, c) = self.size;
        self.pixels.len() / (h * w * c).max(1)
    }

    /// Whether it holds no frames.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// The frame at the dataset's global frame index `index`.
    pub fn frame(&self, index: i64) -> Result<&[u8]> {
        let (h, w, c) = self.size;
        let frame = h * w * c;
        usize::try_from(index)
            .ok()
            .filter(|i| *i < self.len())
            .map(|i| &self.pixels[i * frame..(i + 1) * frame])
            .ok_or_else(|| Error::CameraFrame {
                camera: self.name.clone(),
                index,
                frames: self.len(),
            })
    }
}

fn image_features(data: &LeRobotDataset) -> Vec<String> {
    data.spec
        .features
        .iter()
        .filter(|f| matches!(f.shape, FeatureShape::Image { .. }))
        .map(|f| f.name.clone())
        .collect()
}

/// The encoders' input for a batch: per camera, the `to` frames of every row (`obs_index`, `rows x
/// to` global frame indices), each through its camera's [`FrameAugment`]: with `draw = Some((seed,
/// step))` a training draw per (row, camera, observed step), else the centre crop. Rows are
/// prepared in parallel; the result does not depend on the thread count.
pub fn batch_frames(
    cameras: &[CameraFrames],
    augment: &[FrameAugment],
    obs_index: &[i64],
    to: usize,
    draw: Option<(u64, u64)>,
) -> Result<Vec<Vec<f32>>> {
    cameras
        .iter()
        .zip(augment)
        .enumerate()
        .map(|(k, (camera, augment))| {
            let rows: Vec<Vec<f32>> = obs_index
                .par_iter()
                .enumerate()
                .map(|(i, index)| {
                    let mut rng = draw.map(|(seed, step)| {
                        frame_rng(seed, step, (i / to) as u64, k as u64, (i % to) as u64)
                    });
                    augment.prepare(camera.frame(*index)?, camera.size, rng.as_mut())
                })
                .collect::<Result<_>>()?;
            Ok(rows.concat())
        })
        .collect()
}
