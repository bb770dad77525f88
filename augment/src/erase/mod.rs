//! `kind = "erase"`: `copies` new episodes per selected episode, each camera frame randomly erased
//! with its own seed (episode, copy, frame, camera). Vectors and task text are kept.

use dpdata_core::rng::Rng;
use dpdata_media::images::{decode, FrameFormat};
use dpdata_schemas::{Column, DatasetSpec, Episode, FeatureShape};
use serde_json::json;

pub use dpdata_core::random_erasing::{EraseBox, EraseValue, RandomErasing, RandomFill};

use crate::augmentor::{seed_of, Augmentor, Derived, Measures};
use crate::config::EraseConfig;
use crate::{Error, Result};

/// The compiled erase step.
#[derive(Debug, Clone)]
pub struct Erase {
    step: usize,
    /// Feature index and name of each erased camera.
    cameras: Vec<(usize, String)>,
    copies: usize,
    transform: RandomErasing,
}

fn step_error(step: usize, key: &str, message: impl Into<String>) -> Error {
    Error::Step {
        step,
        kind: "erase",
        key: key.into(),
        message: message.into(),
    }
}

impl Erase {
    /// Compiles the config of step `step` against the dataset's features.
    pub fn compile(step: usize, config: &EraseConfig, spec: &DatasetSpec) -> Result<Erase> {
        let images: Vec<(usize, String)> = spec
            .features
            .iter()
            .enumerate()
            .filter(|(_, f)| matches!(f.shape, FeatureShape::Image { .. }))
            .map(|(i, f)| (i, f.name.clone()))
            .collect();
        if images.is_empty() {
            return Err(step_error(
                step,
                "kind",
                "the dataset has no image feature: erasing needs a camera (map one with `image = [H, W]` or an `img` array at ingest)",
            ));
        }
        let cameras = if config.cameras.is_empty() {
            images
        } else {
            config
                .cameras
                .iter()
                .map(|name| {
                    images
                        .iter()
                        .find(|(_, n)| n == name)
                        .cloned()
                        .ok_or_else(|| {
                            let known: Vec<String> =
                                images.iter().map(|(_, n)| format!("`{n}`")).collect();
                            step_error(
                                step,
                                "cameras",
                                format!("`{name}` is not an image feature of the dataset (its cameras: {})", known.join(", ")),
                            )
                        })
                })
                .collect::<Result<_>>()?
        };
        Ok(Erase {
            step,
            cameras,
            copies: config.copies,
            transform: config.transform(),
        })
    }
}

impl Augmentor for Erase {
    fn kind(&self) -> &'static str {
        "erase"
    }

    fn derive(&self, parent: &Episode, parent_index: usize, seed: u64) -> Result<Vec<Derived>> {
        (0..self.copies)
            .map(|copy| {
                let mut episode = parent.clone();
                let mut erased = Vec::new();
                for (camera, (index, name)) in self.cameras.iter().enumerate() {
                    let Some(Column::Image(frames)) = episode.columns.get_mut(*index) else {
                        continue;
                    };
                    for (frame_index, bytes) in frames.iter_mut().enumerate() {
                        let context =
                            format!("episode {parent_index}, `{name}`, frame {frame_index}");
                        let mut frame = decode(bytes, &context)?;
                        let mut rng = Rng::new(seed_of(&[
                            seed,
                            copy as u64,
                            frame_index as u64,
                            camera as u64,
                        ]));
                        let (h, w) = (frame.height as usize, frame.width as usize);
                        let area = self.transform.apply(
                            &mut frame.pixels,
                            h,
                            w,
                            frame.channels as usize,
                            &mut rng,
                        );
                        erased.push(area.map(|a| a.area_fraction(h, w)));
                        if area.is_some() {
                            *bytes = FrameFormat::encode_like(
                                bytes,
                                &frame.pixels,
                                (frame.width, frame.height, frame.channels),
                            )?;
                        }
                    }
                }
                let count = erased.iter().flatten().count();
                Ok(Derived {
                    episode,
                    params: json!({
                        "step": self.step,
                        "copy": copy,
                        "cameras": self.cameras.iter().map(|(_, n)| n).collect::<Vec<_>>(),
                        "transform": self.transform,
                        "images": erased.len(),
                        "erased": count,
                    }),
                    seed: Some(seed),
                    measures: Measures {
                        erased,
                        ..Measures::default()
                    },
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpdata_media::images::encode_png;
    use dpdata_schemas::{EpisodeOrigin, FeatureSpec};

    fn dataset() -> (DatasetSpec, Episode) {
        let spec = DatasetSpec::new(
            10,
            vec![
                FeatureSpec::vector("observation.state", 1, None),
                FeatureSpec::image("observation.image", 16, 16, 3),
            ],
        );
        let png = encode_png(&[200u8; 16 * 16 * 3], 16, 16, 3).expect("png");
        let episode = Episode {
            task: "t".into(),
            length: 20,
            columns: vec![Column::Vector(vec![0.0; 20]), Column::Image(vec![png; 20])],
            origin: EpisodeOrigin {
                input: 0,
                source_episode: 0,
                from_frame: 0,
                to_frame: 20,
            },
        };
        (spec, episode)
    }

    #[test]
    fn copies_are_seeded_and_differ_from_each_other() {
        let (spec, episode) = dataset();
        let config = EraseConfig {
            copies: 2,
            p: 1.0,
            scale: [0.05, 0.2],
            ratio: [0.5, 2.0],
            ..EraseConfig::default()
        };
        let erase = Erase::compile(1, &config, &spec).expect("compile");
        let a = erase.derive(&episode, 0, 42).expect("derive");
        let b = erase.derive(&episode, 0, 42).expect("derive");
        assert_eq!(a, b);
        assert_eq!(a.len(), 2);
        assert_ne!(a[0].episode.columns[1], a[1].episode.columns[1]);
        assert_eq!(a[0].episode.columns[0], episode.columns[0]);
        assert_eq!(a[0].measures.erased.iter().flatten().count(), 20);
        let c = erase.derive(&episode, 0, 43).expect("derive");
        assert_ne!(a[0].episode.columns[1], c[0].episode.columns[1]);
    }

    #[test]
    fn no_camera_and_unknown_camera_are_refused() {
        let (mut spec, _) = dataset();
        let mut config = EraseConfig {
            cameras: vec!["observation.wrist".into()],
            ..EraseConfig::default()
        };
        let err = Erase::compile(2, &config, &spec).expect_err("unknown camera");
        assert!(
            err.to_string().contains("steps[2] (erase), key `cameras`"),
            "{err}"
        );
        spec.features.pop();
        config.cameras.clear();
        let err = Erase::compile(2, &config, &spec).expect_err("no camera");
        assert!(err.to_string().contains("no image feature"), "{err}");
    }
}
