//! Occluding an evaluation's camera frames (`dpdata eval --occlude patch:SIZE[:fixed|moving]`): a
//! black square over every frame the policy observes, placed at random, seeded per episode; a
//! `fixed` patch keeps the place drawn at the episode's first frame, a `moving` one draws a new
//! place for every frame (the seed study's test of robustness to occlusion).

use std::fmt;

use dpdata_core::rng::Rng;

use crate::error::{Error, Result};

/// Whether the patch moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// One place per episode.
    Fixed,
    /// A new place every frame.
    Moving,
}

/// A black square of `size` pixels a side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Occlusion {
    /// Side in pixels of the frames as the simulator renders them.
    pub size: usize,
    /// Whether it moves.
    pub motion: Motion,
}

impl Occlusion {
    /// Parses `patch:SIZE`, `patch:SIZE:fixed` or `patch:SIZE:moving`.
    pub fn parse(text: &str) -> Result<Occlusion> {
        let bad = |reason: &str| Error::Setting {
            name: "--occlude",
            value: format!("`{text}`"),
            reason: reason.into(),
        };
        let mut parts = text.split(':');
        if parts.next() != Some("patch") {
            return Err(bad("must start with `patch:` (patch:SIZE[:fixed|moving])"));
        }
        let size = parts
            .next()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|v| *v > 0)
            .ok_or_else(|| bad("needs a positive patch size in pixels: patch:SIZE"))?;
        let motion = match parts.next() {
            None | Some("fixed") => Motion::Fixed,
            Some("moving") => Motion::Moving,
            Some(_) => return Err(bad("the motion is `fixed` or `moving`")),
        };
        if parts.next().is_some() {
            return Err(bad("has more than patch:SIZE:MOTION"));
        }
        Ok(Occlusion { size, motion })
    }

    /// The occluder of the episode of `seed`.
    pub fn for_episode(self, seed: u64) -> Occluder {
        Occluder {
            occlusion: self,
            rng: Rng::new(seed.wrapping_mul(0x94D0_49BB_1331_11EB) ^ 0x00CC_10DE),
            place: None,
        }
    }
}

impl fmt::Display for Occlusion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let motion = match self.motion {
            Motion::Fixed => "fixed",
            Motion::Moving => "moving",
        };
        write!(f, "patch:{}:{motion}", self.size)
    }
}

/// One episode's patch.
#[derive(Debug, Clone)]
pub struct Occluder {
    occlusion: Occlusion,
    rng: Rng,
    place: Option<(usize, usize)>,
}

impl Occluder {
    /// Blacks out the patch in `frame` (HWC bytes of `(height, width, channels)`); a patch larger
    /// than the frame covers all of it.
    pub fn cover(&mut self, frame: &mut [u8], (height, width, channels): (usize, usize, usize)) {
        let (ph, pw) = (
            self.occlusion.size.min(height),
            self.occlusion.size.min(width),
        );
        let (top, left) = match (self.occlusion.motion, self.place) {
            (Motion::Fixed, Some(place)) => place,
            _ => {
                let place = (
                    self.rng.below(height - ph + 1),
                    self.rng.below(width - pw + 1),
                );
                self.place = Some(place);
                place
            }
        };
        for row in top..top + ph {
            let start = (row * width + left) * channels;
            frame[start..start + pw * channels].fill(0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn black(frame: &[u8]) -> Vec<usize> {
        frame
            .chunks_exact(3)
            .enumerate()
            .filter(|(_, p)| p.iter().all(|v| *v == 0))
            .map(|(i, _)| i)
            .collect()
    }

    #[test]
    fn patches_are_black_squares_fixed_or_moving_and_seeded() {
        let size = (16, 12, 3);
        let occlude = |text: &str, seed: u64| {
            let mut occluder = Occlusion::parse(text).expect("parse").for_episode(seed);
            (0..5)
                .map(|_| {
                    let mut frame = vec![200u8; 16 * 12 * 3];
                    occluder.cover(&mut frame, size);
                    black(&frame)
                })
                .collect::<Vec<_>>()
        };
        let fixed = occlude("patch:4", 3);
        assert_eq!(fixed[0].len(), 16);
        let (first, last) = (fixed[0][0], fixed[0][15]);
        assert_eq!((last / 12 - first / 12, last % 12 - first % 12), (3, 3));
        assert!(fixed.iter().all(|f| *f == fixed[0]), "a fixed patch stays");
        assert_eq!(occlude("patch:4:fixed", 3), fixed);
        let moving = occlude("patch:4:moving", 3);
        assert!(moving.iter().all(|f| f.len() == 16));
        assert!(
            moving.iter().any(|f| *f != moving[0]),
            "a moving patch moves"
        );
        assert_eq!(occlude("patch:4:moving", 3), moving, "seeded");
        assert_ne!(occlude("patch:4:moving", 4), moving, "per episode");
        assert_eq!(
            occlude("patch:40", 1)[0].len(),
            16 * 12,
            "larger than the frame"
        );
        for (text, says) in [
            ("square:4", "must start with `patch:`"),
            ("patch:0", "positive patch size"),
            ("patch:4:sideways", "`fixed` or `moving`"),
            ("patch:4:fixed:x", "more than"),
        ] {
            let error = Occlusion::parse(text).expect_err(text).to_string();
            assert!(error.contains(says) && error.contains(text), "{error}");
        }
        assert_eq!(
            Occlusion::parse("patch:6").expect("parse").to_string(),
            "patch:6:fixed"
        );
    }
}
