//! The cameras of a training run ([`CameraLoader`]): which image features it observes, their
//! encoders' shapes, every frame decoded once, and each step's encoder inputs with the training
//! draws (random crop, online augmentation) or the evaluation's centre crop.

use std::path::Path;

use super::augment::{Augmentation, FrameAugment};
use super::frames::{batch_frames, CameraFrames};
use crate::error::{Error, Result};
use crate::nn::vision::{CameraInput, VisionSettings};
use crate::training::data::ChunkData;

/// The frames and preparations of an image-conditioned run's cameras.
#[derive(Debug)]
pub(crate) struct CameraLoader {
    frames: Vec<CameraFrames>,
    train: Vec<FrameAugment>,
    eval: Vec<FrameAugment>,
    inputs: Vec<CameraInput>,
}

impl CameraLoader {
    /// Decodes the cameras `vision` asks for (every image feature of the chunks when it names
    /// none) from the dataset at `dataset`, whose chunks are `data`.
    pub(crate) fn open(
        dataset: &Path,
        data: &ChunkData,
        vision: &VisionSettings,
    ) -> Result<CameraLoader> {
        let names = if vision.cameras.is_empty() {
            data.file.spec.image_features.clone()
        } else {
            vision.cameras.clone()
        };
        if names.is_empty() {
            return Err(Error::Dataset {
                path: dataset.to_path_buf(),
                reason: "has no image feature in its chunks for --encoder to read".into(),
            });
        }
        let augmentations = vision
            .augment
            .iter()
            .map(|text| Augmentation::parse(text))
            .collect::<Result<Vec<_>>>()?;
        let frames = CameraFrames::open(dataset, &names)?;
        let mut loader = CameraLoader {
            frames: Vec::new(),
            train: Vec::new(),
            eval: Vec::new(),
            inputs: Vec::new(),
        };
        for camera in &frames {
            let (height, width, channels) = camera.size();
            let [ch, cw] = vision.crop_for(height, width);
            if ch == 0 || cw == 0 || ch > height || cw > width {
                return Err(Error::Setting {
                    name: "--crop",
                    value: format!("{ch},{cw}"),
                    reason: format!(
                        "must fit camera `{}`'s {height}x{width} frames",
                        camera.name()
                    ),
                });
            }
            let encoder = vision.encoder.config(ch, cw, channels);
            encoder.validate()?;
            loader
                .train
                .push(FrameAugment::new((ch, cw), &augmentations));
            loader.eval.push(FrameAugment::new((ch, cw), &[]));
            loader.inputs.push(CameraInput {
                name: camera.name().to_string(),
                frame: [height, width, channels],
                encoder,
            });
        }
        loader.frames = frames;
        Ok(loader)
    }

    /// The cameras as the run file records them.
    pub(crate) fn inputs(&self) -> &[CameraInput] {
        &self.inputs
    }

    /// Features every observed step adds to the condition (all cameras together).
    pub(crate) fn features(&self) -> usize {
        self.inputs.iter().map(|c| c.encoder.features).sum()
    }

    /// Each camera's encoder input for chunk rows `rows`: with `draw = Some((seed, step))` the
    /// training draw of that step, else the centre crop.
    pub(crate) fn batch(
        &self,
        data: &ChunkData,
        rows: &[usize],
        draw: Option<(u64, u64)>,
    ) -> Result<Vec<Vec<f32>>> {
        let to = data.file.spec.obs_horizon;
        let index: Vec<i64> = rows
            .iter()
            .flat_map(|row| &data.obs_index[row * to..(row + 1) * to])
            .copied()
            .collect();
        let prepare = if draw.is_some() {
            &self.train
        } else {
            &self.eval
        };
        batch_frames(&self.frames, prepare, &index, to, draw)
    }
}
