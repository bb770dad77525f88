//! The stated ceilings of settings that size memory before any data is read: a value past one is a
//! config error naming the key, never an allocation sized by the setting itself.

use crate::{Error, Result};

/// The longest window (`obs_horizon`, `pred_horizon`, `action_horizon`), in frames. Diffusion
/// Policy predicts 16, ACT 100, pi0 50; each window row holds this many frames of every dim.
pub const MAX_HORIZON: usize = 1_000;

/// The highest output rate, in Hz: each second of a log becomes this many frames.
pub const MAX_FPS: u32 = 10_000;

/// The largest side of a camera image an ingest resizes to, in pixels.
pub const MAX_IMAGE_SIDE: u32 = 8_192;

/// The most new episodes an augment step derives from each selected episode.
pub const MAX_COPIES: usize = 1_000;

/// The largest video file a dataset rolls over at (`[output.video] file_size_mb`), in MiB: 1 TiB
/// (0 puts every episode in a file of its own).
pub const MAX_VIDEO_FILE_MB: u64 = 1 << 20;

/// `value` of `key` within `min..=max`, else an error that states the bound.
pub fn check_range<T: PartialOrd + std::fmt::Display>(
    key: &str,
    value: T,
    min: T,
    max: T,
    unit: &str,
) -> Result<()> {
    if value < min || value > max {
        return Err(Error::config(
            key,
            format!("{value} is outside {min}..={max} {unit}"),
        ));
    }
    Ok(())
}
