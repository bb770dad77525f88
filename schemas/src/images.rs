//! PNG encoding and decoding of frames, and per-channel image statistics sampled as LeRobot samples them.

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

use crate::stats::VectorStats;
use crate::{Error, Result};

/// The color type of `channels` 8-bit channels.
fn color_type(channels: u32) -> Result<ExtendedColorType> {
    match channels {
        1 => Ok(ExtendedColorType::L8),
        3 => Ok(ExtendedColorType::Rgb8),
        4 => Ok(ExtendedColorType::Rgba8),
        other => Err(Error::invalid(
            "image",
            format!("{other} channels: only 1, 3 or 4 are supported"),
        )),
    }
}

/// Encodes an HWC u8 frame as PNG (fast compression, adaptive filter).
pub fn encode_png(pixels: &[u8], width: u32, height: u32, channels: u32) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(pixels.len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
        .write_image(pixels, width, height, color_type(channels)?)
        .map_err(|source| Error::Image {
            context: format!("{width}x{height}x{channels} frame"),
            error: source,
        })?;
    Ok(out)
}

/// A decoded frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Channels.
    pub channels: u32,
    /// HWC bytes.
    pub pixels: Vec<u8>,
}

/// Decodes a PNG or JPEG frame into 8-bit pixels, keeping its channel count (1, 3 or 4).
pub fn decode(bytes: &[u8], context: &str) -> Result<Frame> {
    decode_with(bytes, context, image::Limits::default())
}

/// [`decode`], refusing (before anything is allocated for the pixels) a frame whose header declares
/// more than `height x width`: what a reader of untrusted frames of a known size calls.
pub fn decode_at_most(bytes: &[u8], context: &str, [height, width]: [u32; 2]) -> Result<Frame> {
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    decode_with(bytes, context, limits)
}

fn decode_with(bytes: &[u8], context: &str, limits: image::Limits) -> Result<Frame> {
    let failed = |source| Error::Image {
        context: context.into(),
        error: source,
    };
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| failed(image::ImageError::IoError(e)))?;
    reader.limits(limits);
    let image = reader.decode().map_err(failed)?;
    let (width, height) = (image.width(), image.height());
    let (channels, pixels) = match image.color().channel_count() {
        1 | 2 => (1, image.into_luma8().into_raw()),
        4 => (4, image.into_rgba8().into_raw()),
        _ => (3, image.into_rgb8().into_raw()),
    };
    Ok(Frame {
        width,
        height,
        channels,
        pixels,
    })
}

/// The `(width, height)` a PNG or JPEG frame's header declares, read without decoding its pixels.
pub fn dimensions(bytes: &[u8]) -> std::result::Result<(u32, u32), image::ImageError> {
    image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(image::ImageError::IoError)?
        .into_dimensions()
}

/// Whether `bytes` start with the PNG signature.
pub fn is_png(bytes: &[u8]) -> bool {
    bytes.starts_with(b"\x89PNG\r\n\x1a\n")
}

/// LeRobot's `estimate_num_samples`: about 100 frames for short episodes, `len^0.75` for long ones.
pub fn sample_count(length: usize) -> usize {
    let power = (length as f64).powf(0.75) as usize;
    length.min(100).max(power.min(10_000))
}

/// LeRobot's sampled frame indices: `round(linspace(0, len - 1, n))`.
pub fn sample_indices(length: usize) -> Vec<usize> {
    let n = sample_count(length);
    if n <= 1 {
        return vec![0; n.min(length)];
    }
    (0..n)
        .map(|i| ((i as f64) * (length - 1) as f64 / (n - 1) as f64).round_ties_even() as usize)
        .collect()
}

/// Per-channel stats of sampled frames in [0, 1] (values / 255), computed exactly from 256-bin
/// histograms. `count` is the number of sampled frames, as LeRobot reports it.
pub fn channel_stats(
    frames: &[Vec<u8>],
    channels: u32,
    context: &str,
) -> Result<(VectorStats, u64)> {
    let c = channels as usize;
    let mut histograms = vec![[0u64; 256]; c];
    let sampled = sample_indices(frames.len());
    for &i in &sampled {
        let frame = decode(&frames[i], &format!("{context}, frame {i}"))?;
        let step = if frame.width.max(frame.height) >= 300 {
            (frame.width.max(frame.height) / 150) as usize
        } else {
            1
        };
        let (w, fc) = (frame.width as usize, frame.channels as usize);
        if step == 1 && fc == c {
            // Every pixel: one pass, channel by channel.
            for (channel, histogram) in histograms.iter_mut().enumerate() {
                for v in frame.pixels.iter().skip(channel).step_by(c) {
                    histogram[*v as usize] += 1;
                }
            }
            continue;
        }
        for line in frame.pixels.chunks_exact(w * fc).step_by(step) {
            for pixel in line.chunks_exact(fc).step_by(step) {
                for (h, v) in histograms.iter_mut().zip(pixel) {
                    h[*v as usize] += 1;
                }
            }
        }
    }
    let mut stats = VectorStats::new(c);
    for (dim, histogram) in stats.dims.iter_mut().zip(&histograms) {
        for (value, count) in histogram.iter().enumerate() {
            dim.push_repeated(value as f64 / 255.0, *count);
        }
    }
    Ok((stats, sampled.len() as u64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips() {
        let pixels: Vec<u8> = (0..8 * 4 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let png = encode_png(&pixels, 8, 4, 3).expect("encode");
        assert!(is_png(&png));
        let frame = decode(&png, "test").expect("decode");
        assert_eq!((frame.width, frame.height, frame.channels), (8, 4, 3));
        assert_eq!(frame.pixels, pixels);
    }

    #[test]
    fn sampling_follows_lerobot() {
        assert_eq!(sample_count(50), 50);
        assert_eq!(sample_count(300), 100);
        assert_eq!(sample_count(479), 102);
        assert_eq!(sample_count(1000), 177);
        let idx = sample_indices(479);
        assert_eq!((idx[0], idx[1], idx[101]), (0, 5, 478));
    }

    #[test]
    fn channel_stats_are_exact() {
        let frames: Vec<Vec<u8>> = [0u8, 255]
            .iter()
            .map(|v| encode_png(&[*v, 0, 51, *v, 0, 51], 2, 1, 3).expect("png"))
            .collect();
        let (stats, count) = channel_stats(&frames, 3, "test").expect("stats");
        assert_eq!(count, 2);
        assert_eq!(stats.dims[0].mean, 0.5);
        assert_eq!(stats.dims[1].max, 0.0);
        assert!((stats.dims[2].mean - 0.2).abs() < 1e-12);
    }
}
