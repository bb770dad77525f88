//! Random erasing (Zhong et al.) exactly as torchvision's `RandomErasing` draws it: one draw against
//! `p`, then up to 10 attempts of an area `U(scale) * H * W` and a log-uniform aspect `h / w` in
//! `ratio`, `h = round(sqrt(area * aspect))`, `w = round(sqrt(area / aspect))` (ties to even, as
//! Python's `round`), kept only if it fits strictly (`h < H`, `w < W`), top-left uniform over the
//! places it fits. No fit in 10 attempts leaves the image unchanged. The same function serves the
//! `erase` augmentor (dpdata-augment) and, per sample, the trainer's online augmentation
//! (dpdata-train), so both erase alike.

use crate::key_value::{self, OutOfRange};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Attempts at a box that fits before the image is left as it is.
pub const ATTEMPTS: usize = 10;

/// What the erased box is filled with.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum EraseValue {
    /// One byte for every channel.
    Byte(u8),
    /// One byte per channel.
    PerChannel(Vec<u8>),
    /// `"random"`: a uniform byte per pixel and channel.
    Named(RandomFill),
}

/// The one named fill.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RandomFill {
    /// Uniform bytes.
    Random,
}

impl Default for EraseValue {
    fn default() -> Self {
        EraseValue::Byte(0)
    }
}

/// The parameters of random erasing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RandomErasing {
    /// Probability that an image is erased.
    pub p: f64,
    /// Erased area as a fraction of the image, `[low, high]`.
    pub scale: [f64; 2],
    /// Aspect ratio `h / w`, `[low, high]`, drawn log-uniformly.
    pub ratio: [f64; 2],
    /// The fill.
    pub value: EraseValue,
}

/// One erased box, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct EraseBox {
    /// First row.
    pub top: usize,
    /// First column.
    pub left: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
}

impl EraseBox {
    /// The box's share of an image of `height x width`.
    pub fn area_fraction(&self, height: usize, width: usize) -> f64 {
        (self.height * self.width) as f64 / (height * width) as f64
    }
}

impl Default for RandomErasing {
    fn default() -> Self {
        RandomErasing {
            p: Self::default_p(),
            scale: Self::default_scale(),
            ratio: Self::default_ratio(),
            value: EraseValue::default(),
        }
    }
}

impl RandomErasing {
    /// torchvision's default `p`.
    pub fn default_p() -> f64 {
        0.5
    }

    /// torchvision's default `scale`.
    pub fn default_scale() -> [f64; 2] {
        [0.02, 0.33]
    }

    /// torchvision's default `ratio`.
    pub fn default_ratio() -> [f64; 2] {
        [0.3, 3.3]
    }

    /// Its keys, as `dpdata train --augment erase:KEY=VALUE,...` and an augment config's `erase`
    /// step spell them.
    pub const KEYS: &'static str = "p, scale, ratio, value";

    /// Sets `key` from its `KEY=VALUE` text (`p=0.5`, `scale=0.02-0.33`, `ratio=0.3-3.3`,
    /// `value=0`); an error names the key.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), String> {
        match key {
            "p" => self.p = key_value::number(key, value)?,
            "scale" => self.scale = key_value::range(key, value)?,
            "ratio" => self.ratio = key_value::range(key, value)?,
            "value" => self.value = EraseValue::Byte(key_value::byte(key, value)?),
            other => return Err(format!("has no key `{other}` (erase takes {})", Self::KEYS)),
        }
        Ok(())
    }

    /// Checks the ranges; an error gives the key and what is wrong.
    pub fn check(&self) -> Result<(), OutOfRange> {
        if !(0.0..=1.0).contains(&self.p) {
            return Err(OutOfRange::new(
                "p",
                format!("{} is not a probability in [0, 1]", self.p),
            ));
        }
        let [s0, s1] = self.scale;
        if !(s0 > 0.0 && s0 <= s1 && s1 <= 1.0) {
            return Err(OutOfRange::new(
                "scale",
                format!("[{s0}, {s1}] must satisfy 0 < low <= high <= 1"),
            ));
        }
        let [r0, r1] = self.ratio;
        if !(r0 > 0.0 && r0 <= r1 && r1.is_finite()) {
            return Err(OutOfRange::new(
                "ratio",
                format!("[{r0}, {r1}] must satisfy 0 < low <= high"),
            ));
        }
        Ok(())
    }

    /// Draws the box for an image of `height x width`, or `None` when the image stays as it is
    /// (the draw against `p`, or 10 attempts without a fit).
    pub fn draw(&self, height: usize, width: usize, rng: &mut Rng) -> Option<EraseBox> {
        if rng.uniform() >= self.p {
            return None;
        }
        let area = (height * width) as f64;
        let (log_r0, log_r1) = (self.ratio[0].ln(), self.ratio[1].ln());
        for _ in 0..ATTEMPTS {
            let erase_area = area * rng.range(self.scale[0], self.scale[1]);
            let aspect = rng.range(log_r0, log_r1).exp();
            let h = (erase_area * aspect).sqrt().round_ties_even() as usize;
            let w = (erase_area / aspect).sqrt().round_ties_even() as usize;
            if !(h < height && w < width) {
                continue;
            }
            let top = rng.below(height - h + 1);
            let left = rng.below(width - w + 1);
            return Some(EraseBox {
                top,
                left,
                height: h,
                width: w,
            });
        }
        None
    }

    /// Erases an HWC frame in place; returns the box, if any. Pixels outside it are untouched.
    pub fn apply(
        &self,
        pixels: &mut [u8],
        height: usize,
        width: usize,
        channels: usize,
        rng: &mut Rng,
    ) -> Option<EraseBox> {
        let area = self.draw(height, width, rng)?;
        for row in area.top..area.top + area.height {
            let line = &mut pixels[(row * width + area.left) * channels
                ..(row * width + area.left + area.width) * channels];
            for pixel in line.chunks_exact_mut(channels) {
                match &self.value {
                    EraseValue::Byte(v) => pixel.fill(*v),
                    EraseValue::PerChannel(values) => {
                        for (p, v) in pixel.iter_mut().zip(values.iter().cycle()) {
                            *p = *v;
                        }
                    }
                    EraseValue::Named(RandomFill::Random) => {
                        for p in pixel.iter_mut() {
                            *p = (rng.next_u64() >> 56) as u8;
                        }
                    }
                }
            }
        }
        Some(area)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ten_thousand_draws_follow_the_parameters() {
        let erasing = RandomErasing {
            p: 0.5,
            scale: [0.02, 0.33],
            ratio: [0.3, 3.3],
            value: EraseValue::Byte(0),
        };
        let (h, w) = (96, 96);
        let mut rng = Rng::new(11);
        let draws = 10_000;
        let mut erased = 0;
        let mut areas = Vec::new();
        for _ in 0..draws {
            let Some(b) = erasing.draw(h, w, &mut rng) else {
                continue;
            };
            erased += 1;
            assert!(b.top + b.height <= h && b.left + b.width <= w);
            // h and w are rounded: the box must come from some unrounded h', w' within 0.5 of them
            // whose area share lies in `scale` and whose aspect h' / w' lies in `ratio`.
            let (bh, bw) = (b.height as f64, b.width as f64);
            let area = (h * w) as f64;
            let (low, high) = (
                ((bh - 0.5) * (bw - 0.5)) / area,
                ((bh + 0.5) * (bw + 0.5)) / area,
            );
            assert!(
                high >= 0.02 && low <= 0.33,
                "area share {} of {}x{}",
                b.area_fraction(h, w),
                b.height,
                b.width
            );
            let (lowest, highest) = ((bh - 0.5) / (bw + 0.5), (bh + 0.5) / (bw - 0.5));
            assert!(
                highest >= 0.3 && lowest <= 3.3,
                "aspect {}x{}",
                b.height,
                b.width
            );
            areas.push(b.area_fraction(h, w));
        }
        let share = erased as f64 / draws as f64;
        let se = (0.5f64 * 0.5 / draws as f64).sqrt();
        let mean = areas.iter().sum::<f64>() / areas.len() as f64;
        println!("erased share {share} (p 0.5, standard error {se:.4}); mean area {mean:.4}");
        assert!((share - 0.5).abs() < 2.0 * se, "share {share}");
        // Drawn uniformly in `scale` (boxes too long for the image drawn again): the mean area lies
        // well inside the range.
        assert!((0.12..0.2).contains(&mean), "mean area {mean}");
    }

    #[test]
    fn pixels_outside_the_box_are_unchanged_and_the_fill_is_as_asked() {
        let (h, w, c) = (32, 24, 3);
        let original: Vec<u8> = (0..h * w * c).map(|i| (i % 251) as u8 + 1).collect();
        for value in [
            EraseValue::Byte(0),
            EraseValue::PerChannel(vec![10, 20, 30]),
            EraseValue::Named(RandomFill::Random),
        ] {
            let erasing = RandomErasing {
                p: 1.0,
                value: value.clone(),
                ..RandomErasing::default()
            };
            let mut pixels = original.clone();
            let b = erasing
                .apply(&mut pixels, h, w, c, &mut Rng::new(5))
                .expect("p = 1 erases");
            for row in 0..h {
                for col in 0..w {
                    let inside = (b.top..b.top + b.height).contains(&row)
                        && (b.left..b.left + b.width).contains(&col);
                    let i = (row * w + col) * c;
                    if !inside {
                        assert_eq!(pixels[i..i + c], original[i..i + c]);
                    } else if let EraseValue::PerChannel(v) = &value {
                        assert_eq!(pixels[i..i + c], v[..]);
                    } else if value == EraseValue::Byte(0) {
                        assert_eq!(pixels[i..i + c], [0, 0, 0]);
                    }
                }
            }
        }
    }

    #[test]
    fn no_fit_leaves_the_image_alone() {
        let erasing = RandomErasing {
            p: 1.0,
            scale: [0.99, 1.0],
            ratio: [1.0, 1.0],
            value: EraseValue::Byte(0),
        };
        assert_eq!(erasing.draw(10, 10, &mut Rng::new(1)), None);
    }

    #[test]
    fn values_parse_from_toml() {
        #[derive(Deserialize)]
        struct V {
            value: EraseValue,
        }
        let parse = |t: &str| toml::from_str::<V>(t).map(|v| v.value);
        assert_eq!(parse("value = 7").ok(), Some(EraseValue::Byte(7)));
        assert_eq!(
            parse("value = [1, 2, 3]").ok(),
            Some(EraseValue::PerChannel(vec![1, 2, 3]))
        );
        assert_eq!(
            parse("value = \"random\"").ok(),
            Some(EraseValue::Named(RandomFill::Random))
        );
        assert!(parse("value = \"noise\"").is_err());
    }
}
