//! Online augmentation of camera frames in the data loader ([`FrameAugment`]): a random crop in
//! training and the centre crop at evaluation (diffusion_policy's `CropRandomizer`), colour jitter,
//! and random erasing with the `erase` augmentor's own draw (`dpdata_core::random_erasing`), then
//! the bytes to [-1, 1] (`v / 255 * 2 - 1`, diffusion_policy's image normalizer). Every draw comes
//! from [`frame_rng`] of (seed, step, row, camera, observed step), so a run reproduces.

use dpdata_core::key_value;
use dpdata_core::random_erasing::RandomErasing;
use dpdata_core::rng::Rng;

use crate::error::{Error, Result};

/// torchvision's `ColorJitter` without hue: each factor drawn uniformly in `[max(0, 1 - x), 1 + x]`
/// for its amount `x` (0 leaves that property alone), applied in a fixed order (brightness, contrast,
/// saturation; torchvision shuffles the order per image), on values in [0, 1], clamped, rounded
/// back to bytes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorJitter {
    /// Scales every value.
    pub brightness: f64,
    /// Blends with the frame's mean gray.
    pub contrast: f64,
    /// Blends with each pixel's gray.
    pub saturation: f64,
}

/// One augmentation of `--augment KIND:KEY=VALUE,...`.
#[derive(Debug, Clone, PartialEq)]
pub enum Augmentation {
    /// `erase:p=0.5,scale=0.005-0.05,ratio=0.3-3.3,value=0` (torchvision's defaults where left out).
    Erase(RandomErasing),
    /// `jitter:brightness=0.2,contrast=0.2,saturation=0.2` (0 where left out).
    Jitter(ColorJitter),
}

impl Augmentation {
    /// Parses one `--augment` value.
    pub fn parse(text: &str) -> Result<Augmentation> {
        let bad = |reason: String| Error::Setting {
            name: "--augment",
            value: format!("`{text}`"),
            reason,
        };
        let (kind, pairs) = key_value::parse(text).map_err(bad)?;
        match kind {
            "erase" => {
                let mut erasing = RandomErasing::default();
                for (key, value) in pairs {
                    erasing.set(key, value).map_err(bad)?;
                }
                erasing.check().map_err(|out| bad(out.to_string()))?;
                Ok(Augmentation::Erase(erasing))
            }
            "jitter" => {
                let mut jitter = ColorJitter {
                    brightness: 0.0,
                    contrast: 0.0,
                    saturation: 0.0,
                };
                for (key, value) in pairs {
                    let amount = key_value::number(key, value).map_err(bad)?;
                    if amount < 0.0 {
                        return Err(bad(format!("`{key}` must be at least 0")));
                    }
                    match key {
                        "brightness" => jitter.brightness = amount,
                        "contrast" => jitter.contrast = amount,
                        "saturation" => jitter.saturation = amount,
                        other => {
                            return Err(bad(format!(
                            "has no key `{other}` (jitter takes brightness, contrast, saturation)"
                        )))
                        }
                    }
                }
                Ok(Augmentation::Jitter(jitter))
            }
            other => Err(bad(format!(
                "has an unknown kind `{other}`: use erase or jitter"
            ))),
        }
    }
}

/// The draws of one observed frame: seeded by the run's seed, the training step, the batch row,
/// the camera and the observed step, mixed so that neighbouring values give unrelated streams.
pub fn frame_rng(seed: u64, step: u64, row: u64, camera: u64, observed: u64) -> Rng {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for v in [step, row, camera, observed] {
        h = (h ^ v).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 31;
    }
    Rng::new(h)
}

/// How a camera's stored frames become the encoder's input.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameAugment {
    /// Rows and columns of the crop (the encoder's input size).
    pub crop: (usize, usize),
    /// Colour jitter, in training only.
    pub jitter: Option<ColorJitter>,
    /// Random erasing, in training only (after the crop and the jitter).
    pub erase: Option<RandomErasing>,
}

impl FrameAugment {
    /// A crop of `crop` and the augmentations (the last of a kind wins).
    pub fn new(crop: (usize, usize), augmentations: &[Augmentation]) -> FrameAugment {
        let mut out = FrameAugment {
            crop,
            jitter: None,
            erase: None,
        };
        for augmentation in augmentations {
            match augmentation {
                Augmentation::Erase(e) => out.erase = Some(e.clone()),
                Augmentation::Jitter(j) => out.jitter = Some(*j),
            }
        }
        out
    }

    /// One stored frame (HWC bytes of `size = (height, width, channels)`) as the encoder's input
    /// (`crop` HWC in [-1, 1]): with `rng`, a training draw (random crop, jitter, erasing); without,
    /// the centre crop alone, as at evaluation.
    pub fn prepare(
        &self,
        frame: &[u8],
        (height, width, channels): (usize, usize, usize),
        rng: Option<&mut Rng>,
    ) -> Result<Vec<f32>> {
        let (ch, cw) = self.crop;
        if frame.len() != height * width * channels {
            return Err(Error::Observation {
                what: "a camera frame",
                got: frame.len(),
                needs: height * width * channels,
                layout: format!("{height}x{width}x{channels} bytes"),
            });
        }
        if ch > height || cw > width || ch == 0 || cw == 0 {
            return Err(Error::Setting {
                name: "crop",
                value: format!("{ch}x{cw}"),
                reason: format!("must fit the camera's {height}x{width} frames"),
            });
        }
        let (top, left, rng) = match rng {
            Some(rng) => (
                rng.below(height - ch + 1),
                rng.below(width - cw + 1),
                Some(rng),
            ),
            None => ((height - ch) / 2, (width - cw) / 2, None),
        };
        let mut crop = Vec::with_capacity(ch * cw * channels);
        for row in top..top + ch {
            let start = (row * width + left) * channels;
            crop.extend_from_slice(&frame[start..start + cw * channels]);
        }
        if let Some(rng) = rng {
            if let Some(jitter) = &self.jitter {
                jitter.apply(&mut crop, channels, rng);
            }
            if let Some(erase) = &self.erase {
                erase.apply(&mut crop, ch, cw, channels, rng);
            }
        }
        Ok(crop
            .iter()
            .map(|v| f32::from(*v) / 255.0 * 2.0 - 1.0)
            .collect())
    }
}

impl ColorJitter {
    fn factor(amount: f64, rng: &mut Rng) -> Option<f64> {
        (amount > 0.0).then(|| rng.range((1.0 - amount).max(0.0), 1.0 + amount))
    }

    /// Jitters an HWC frame in place.
    fn apply(&self, pixels: &mut [u8], channels: usize, rng: &mut Rng) {
        let brightness = Self::factor(self.brightness, rng);
        let contrast = Self::factor(self.contrast, rng);
        let saturation = Self::factor(self.saturation, rng);
        let mut values: Vec<f64> = pixels.iter().map(|v| f64::from(*v) / 255.0).collect();
        let gray = |p: &[f64]| {
            if p.len() >= 3 {
                0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]
            } else {
                p[0]
            }
        };
        if let Some(f) = brightness {
            values
                .iter_mut()
                .for_each(|v| *v = (*v * f).clamp(0.0, 1.0));
        }
        if let Some(f) = contrast {
            let pixels = values.len() / channels;
            let mean = values.chunks_exact(channels).map(gray).sum::<f64>() / pixels.max(1) as f64;
            values
                .iter_mut()
                .for_each(|v| *v = (f * *v + (1.0 - f) * mean).clamp(0.0, 1.0));
        }
        if let Some(f) = saturation {
            for pixel in values.chunks_exact_mut(channels) {
                let g = gray(pixel);
                pixel
                    .iter_mut()
                    .for_each(|v| *v = (f * *v + (1.0 - f) * g).clamp(0.0, 1.0));
            }
        }
        for (out, v) in pixels.iter_mut().zip(&values) {
            *out = (v * 255.0).round() as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 6x8 RGB frame whose byte at (row, col, channel) is `10 row + col + 100 channel`.
    fn frame() -> Vec<u8> {
        (0..6 * 8 * 3)
            .map(|i| {
                let (pixel, c) = (i / 3, i % 3);
                (10 * (pixel / 8) + pixel % 8 + 100 * c) as u8
            })
            .collect()
    }

    fn byte(v: f32) -> u8 {
        ((v + 1.0) / 2.0 * 255.0).round() as u8
    }

    #[test]
    fn evaluation_takes_the_centre_and_training_a_seeded_random_crop() {
        let augment = FrameAugment::new((4, 4), &[]);
        let centre = augment.prepare(&frame(), (6, 8, 3), None).expect("crop");
        assert_eq!(centre.len(), 4 * 4 * 3);
        // The centre of 6x8 at 4x4 starts at (1, 2).
        assert_eq!(byte(centre[0]), 12);
        assert_eq!(byte(centre[3 * 4 * 3 + 3 * 3 + 2]), 4 * 10 + 5 + 200);
        let draw = |step| {
            augment
                .prepare(&frame(), (6, 8, 3), Some(&mut frame_rng(7, step, 0, 0, 0)))
                .expect("crop")
        };
        assert_eq!(draw(1), draw(1), "the same draw reproduces");
        let corners: std::collections::BTreeSet<u8> = (0..200).map(|s| byte(draw(s)[0])).collect();
        // Every top-left corner of a 4x4 crop of 6x8: rows 0-2, columns 0-4.
        let expected: std::collections::BTreeSet<u8> = (0..3)
            .flat_map(|r| (0..5).map(move |c| (10 * r + c) as u8))
            .collect();
        assert_eq!(corners, expected);
    }

    #[test]
    fn training_erases_with_the_augmentors_draw_and_jitter_changes_the_colours() {
        let Augmentation::Erase(erasing) =
            Augmentation::parse("erase:p=1,scale=0.1-0.2").expect("parse")
        else {
            panic!("an erase");
        };
        let augment = FrameAugment::new((6, 8), &[Augmentation::Erase(erasing.clone())]);
        let out = augment
            .prepare(&frame(), (6, 8, 3), Some(&mut frame_rng(1, 2, 3, 0, 1)))
            .expect("erase");
        // The same stream: the crop's two draws (one place each way), then the erasing's.
        let mut rng = frame_rng(1, 2, 3, 0, 1);
        let (_, _) = (rng.below(1), rng.below(1));
        let mut expected = frame();
        let erased = erasing
            .apply(&mut expected, 6, 8, 3, &mut rng)
            .expect("a box");
        let bytes: Vec<u8> = out.iter().map(|v| byte(*v)).collect();
        assert_eq!(bytes, expected);
        let black = bytes.chunks_exact(3).filter(|p| p == &[0, 0, 0]).count();
        assert_eq!(black, erased.height * erased.width);

        let jitter = FrameAugment::new(
            (6, 8),
            &[Augmentation::parse("jitter:brightness=0.5").expect("parse")],
        );
        let out = jitter
            .prepare(&frame(), (6, 8, 3), Some(&mut frame_rng(1, 2, 3, 0, 1)))
            .expect("jitter");
        let original = frame();
        let ratios: Vec<f64> = out
            .iter()
            .zip(&original)
            .filter(|(_, o)| **o > 100 && **o < 150)
            .map(|(v, o)| f64::from(byte(*v)) / f64::from(*o))
            .collect();
        let first = ratios[0];
        assert!(
            (first - 1.0).abs() > 0.01 && (0.5..=1.5).contains(&first),
            "factor {first}"
        );
        assert!(
            ratios.iter().all(|r| (r - first).abs() < 0.02),
            "one brightness factor"
        );
    }

    #[test]
    fn bad_augmentations_and_frames_name_what_is_wrong() {
        for (text, expected) in [
            ("erase:p=2", "`p`"),
            ("erase:scale=0.5", "LOW-HIGH"),
            ("erase:size=3", "no key `size`"),
            ("blur:sigma=1", "unknown kind `blur`"),
            ("jitter:brightness=-1", "at least 0"),
            ("erase:p", "KEY=VALUE"),
        ] {
            let message = Augmentation::parse(text).expect_err(text).to_string();
            assert!(message.contains(expected), "{text}: {message}");
        }
        let augment = FrameAugment::new((10, 4), &[]);
        let message = augment
            .prepare(&frame(), (6, 8, 3), None)
            .expect_err("too tall")
            .to_string();
        assert!(
            message.contains("10x4") && message.contains("6x8"),
            "{message}"
        );
        let message = augment
            .prepare(&frame()[1..], (6, 8, 3), None)
            .expect_err("short")
            .to_string();
        assert!(message.contains("143"), "{message}");
    }
}
