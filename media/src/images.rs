//! PNG encoding and PNG/JPEG decoding of frames, bounded by the size a reader expects.

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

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
}
