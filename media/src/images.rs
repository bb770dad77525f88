//! PNG and JPEG encoding and decoding of frames, bounded by the size a reader expects, and how a
//! dataset stores a camera's frames ([`FrameFormat`]).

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

/// Resizes `width` x `height` RGB rows to `to` (width, height) with a triangle (bilinear)
/// convolution whose support widens with the downscale ratio, as Pillow's and the image crate's
/// do. The arithmetic is fixed-point, so every CPU (AVX2, SSE4.1, NEON or none) gives the same
/// bytes; against the image crate's floating-point filter a pixel differs by at most 1.
pub fn resize_rgb(pixels: &[u8], (width, height): (u32, u32), to: (u32, u32)) -> Result<Vec<u8>> {
    use fast_image_resize::{images, FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};
    let context = format!("{width}x{height} frame resized to {}x{}", to.0, to.1);
    let bad = |e: &dyn std::fmt::Display| Error::invalid(&context, e.to_string());
    let source =
        images::ImageRef::new(width, height, pixels, PixelType::U8x3).map_err(|e| bad(&e))?;
    let mut resized = images::Image::new(to.0, to.1, PixelType::U8x3);
    let triangle = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Bilinear));
    Resizer::new()
        .resize(&source, &mut resized, &triangle)
        .map_err(|e| bad(&e))?;
    Ok(resized.into_vec())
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

/// Whether `bytes` start with a JPEG's start-of-image marker.
pub fn is_jpeg(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0xFF, 0xD8, 0xFF])
}

/// Encodes an HWC u8 frame (1 or 3 channels) as a baseline JPEG of `quality` (1-100), with
/// libjpeg-turbo's accurate DCT and its chroma subsampled 4:2:0 (as Pillow writes it): the same
/// bytes on every CPU.
pub fn encode_jpeg(
    pixels: &[u8],
    width: u32,
    height: u32,
    channels: u32,
    quality: u8,
) -> Result<Vec<u8>> {
    let context = format!("{width}x{height}x{channels} frame");
    crate::turbojpeg::compress(pixels, (width, height), channels, quality, &context)
}

/// The `(width, height, channels)` of an 8-bit, non-interlaced gray, RGB or RGBA PNG, read from
/// its header; `None` for anything else.
fn png_shape(bytes: &[u8]) -> Option<(u32, u32, u32)> {
    // The signature, then the IHDR chunk: length, "IHDR", width, height, depth, color, ..., interlace.
    let ihdr = bytes.get(8..29)?;
    let be = |at: usize| u32::from_be_bytes([ihdr[at], ihdr[at + 1], ihdr[at + 2], ihdr[at + 3]]);
    let channels = match ihdr[17] {
        0 => 1,
        2 => 3,
        6 => 4,
        _ => return None,
    };
    let plain = is_png(bytes) && &ihdr[4..8] == b"IHDR" && ihdr[16] == 8 && ihdr[20] == 0;
    plain.then(|| (be(8), be(12), channels))
}

/// The `(width, height, components)` of an 8-bit JPEG, read from its frame header (the first SOF
/// marker, the segments before it skipped by their lengths); `None` for anything else.
fn jpeg_shape(bytes: &[u8]) -> Option<(u32, u32, u32)> {
    if !is_jpeg(bytes) {
        return None;
    }
    let mut at = 2;
    loop {
        let (&[0xFF, marker], rest) = bytes.get(at..)?.split_first_chunk::<2>()? else {
            return None;
        };
        let length = usize::from(u16::from_be_bytes(*rest.first_chunk::<2>()?));
        // SOF0-SOF15, except DHT (C4), JPG (C8) and DAC (CC).
        if (0xC0..=0xCF).contains(&marker) && ![0xC4, 0xC8, 0xCC].contains(&marker) {
            let header = rest.get(2..8)?;
            let height = u32::from(u16::from_be_bytes([header[1], header[2]]));
            let width = u32::from(u16::from_be_bytes([header[3], header[4]]));
            return (header[0] == 8).then_some((width, height, u32::from(header[5])));
        }
        at += 2 + length;
    }
}

/// How a dataset stores a camera's frames in its data files (a feature's `image_format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FrameFormat {
    /// PNG: lossless, and the same bytes on any machine. A source PNG of the output shape is kept
    /// as it is.
    #[default]
    Png,
    /// JPEG at this quality, every frame encoded from its pixels.
    Jpeg(u8),
    /// As the source stores it: a source PNG or JPEG of the output shape is kept byte for byte (no
    /// decode, no re-encode); a JPEG of another size is resized and encoded as JPEG at this
    /// quality, and raw pixels as PNG.
    Source(u8),
}

/// The JPEG quality a format takes when none is given (where camera JPEGs usually sit).
pub const DEFAULT_JPEG_QUALITY: u8 = 95;

impl FrameFormat {
    /// The bytes to store for one frame of `(width, height, channels)`: `compressed` are the
    /// source's own bytes when it has them (a PNG or JPEG message, a LeRobot image cell), `frame`
    /// makes its pixels at the output shape when they are needed (only then is it called). An
    /// 8-bit PNG or JPEG's shape is read from its header.
    pub fn store<E: From<Error>>(
        self,
        compressed: Option<&[u8]>,
        shape: (u32, u32, u32),
        frame: impl FnOnce() -> std::result::Result<Frame, E>,
    ) -> std::result::Result<Vec<u8>, E> {
        let kept = || Ok(compressed.unwrap_or_default().to_vec());
        let as_png = compressed.is_some_and(|b| png_shape(b) == Some(shape));
        let as_jpeg = compressed.is_some_and(|b| jpeg_shape(b) == Some(shape));
        let encode = |quality: Option<u8>| -> std::result::Result<Vec<u8>, E> {
            let f = frame()?;
            Ok(encode_frame(
                quality,
                &f.pixels,
                (f.width, f.height, f.channels),
            )?)
        };
        match self {
            FrameFormat::Png if as_png => kept(),
            FrameFormat::Png => encode(None),
            FrameFormat::Jpeg(quality) => encode(Some(quality)),
            FrameFormat::Source(_) if as_png || as_jpeg => kept(),
            FrameFormat::Source(quality) if compressed.is_some_and(is_jpeg) => {
                encode(Some(quality))
            }
            FrameFormat::Source(_) => encode(None),
        }
    }

    /// The format an edited frame (a mirror, an erased box) is stored in, given its original
    /// `bytes`: PNG for a PNG, JPEG at [`DEFAULT_JPEG_QUALITY`] for a JPEG.
    pub fn like(bytes: &[u8]) -> FrameFormat {
        match is_jpeg(bytes) {
            true => FrameFormat::Jpeg(DEFAULT_JPEG_QUALITY),
            false => FrameFormat::Png,
        }
    }

    /// Encodes an edited frame of `width` x `height` x `channels` as [`FrameFormat::like`] its
    /// original `bytes`.
    pub fn encode_like(
        bytes: &[u8],
        pixels: &[u8],
        (width, height, channels): (u32, u32, u32),
    ) -> Result<Vec<u8>> {
        let quality = match FrameFormat::like(bytes) {
            FrameFormat::Jpeg(q) => Some(q),
            _ => None,
        };
        encode_frame(quality, pixels, (width, height, channels))
    }
}

/// Encodes a frame as JPEG at `quality`, or as PNG without one or when it has an alpha channel
/// (which a JPEG cannot hold).
fn encode_frame(
    quality: Option<u8>,
    pixels: &[u8],
    (width, height, channels): (u32, u32, u32),
) -> Result<Vec<u8>> {
    match quality {
        Some(q) if channels != 4 => encode_jpeg(pixels, width, height, channels, q),
        _ => encode_png(pixels, width, height, channels),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 16x8 gradient.
    fn gradient() -> Vec<u8> {
        (0..16 * 8 * 3).map(|i| (i * 5 % 256) as u8).collect()
    }

    fn frame_of(pixels: &[u8], width: u32, height: u32) -> Frame {
        Frame {
            width,
            height,
            channels: 3,
            pixels: pixels.to_vec(),
        }
    }

    /// A 640x480 camera-like frame: a lit gradient, a block and sensor noise (a fixed LCG).
    fn camera_frame() -> Vec<u8> {
        let mut state = 12345u32;
        let mut noise = move || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 24) as i32 / 16 - 8
        };
        let mut pixels = Vec::with_capacity(640 * 480 * 3);
        for y in 0..480i32 {
            for x in 0..640i32 {
                let block = (150..270).contains(&y) && (100..260).contains(&x);
                let base = if block {
                    [200, 70, 40]
                } else {
                    [x * 180 / 640 + 40, y * 160 / 480 + 50, 90]
                };
                pixels.extend(base.map(|c| (c + noise()).clamp(0, 255) as u8));
            }
        }
        pixels
    }

    #[test]
    #[allow(unsafe_code)]
    fn the_resizer_is_within_one_of_the_image_crates_triangle_filter_on_every_cpu() {
        use fast_image_resize as fir;
        let pixels = camera_frame();
        let image = image::RgbImage::from_raw(640, 480, pixels.clone()).expect("frame");
        for (width, height) in [(224, 224), (96, 96), (320, 240), (800, 600)] {
            let ours = resize_rgb(&pixels, (640, 480), (width, height)).expect("resize");
            let before = image::imageops::resize(
                &image,
                width,
                height,
                image::imageops::FilterType::Triangle,
            );
            let differences: Vec<u32> = ours
                .iter()
                .zip(before.as_raw())
                .map(|(a, b)| u32::from(a.abs_diff(*b)))
                .collect();
            let mean = differences.iter().sum::<u32>() as f64 / differences.len() as f64;
            let max = differences.iter().max().copied();
            assert_eq!(ours.len(), before.as_raw().len());
            assert!(max <= Some(1), "{width}x{height}: max {max:?}");
            assert!(mean < 0.25, "{width}x{height}: mean {mean}");
            assert!(
                mean > 0.0,
                "{width}x{height}: a different filter, not a copy"
            );
            // Every instruction set this CPU has gives the same bytes as the portable code.
            let source = fir::images::ImageRef::new(640, 480, &pixels, fir::PixelType::U8x3)
                .expect("source");
            let triangle = fir::ResizeOptions::new()
                .resize_alg(fir::ResizeAlg::Convolution(fir::FilterType::Bilinear));
            let mut extensions = vec![fir::CpuExtensions::None];
            #[cfg(target_arch = "x86_64")]
            extensions.extend([fir::CpuExtensions::Sse4_1, fir::CpuExtensions::Avx2]);
            #[cfg(target_arch = "aarch64")]
            extensions.push(fir::CpuExtensions::Neon);
            for extension in extensions.into_iter().filter(|e| e.is_supported()) {
                let mut resizer = fir::Resizer::new();
                // SAFETY: only extensions this CPU reports as supported are set.
                unsafe { resizer.set_cpu_extensions(extension) };
                let mut resized = fir::images::Image::new(width, height, fir::PixelType::U8x3);
                resizer
                    .resize(&source, &mut resized, &triangle)
                    .expect("resize");
                assert_eq!(resized.buffer(), ours.as_slice(), "{extension:?}");
            }
        }
        let short = resize_rgb(&pixels[..100], (640, 480), (224, 224)).expect_err("short");
        assert!(short.to_string().contains("640x480 frame"), "{short}");
    }

    #[test]
    fn jpeg_round_trips_within_its_quality_and_its_header_is_read() {
        let pixels = gradient();
        let jpeg = encode_jpeg(&pixels, 16, 8, 3, 95).expect("encode");
        assert!(is_jpeg(&jpeg) && !is_png(&jpeg));
        assert_eq!(jpeg_shape(&jpeg), Some((16, 8, 3)));
        assert_eq!(dimensions(&jpeg).expect("dimensions"), (16, 8));
        let frame = decode(&jpeg, "test").expect("decode");
        assert_eq!((frame.width, frame.height, frame.channels), (16, 8, 3));
        // A camera's frame (smooth color, sensor noise) comes back within its quality; the 16x8
        // gradient changes color every pixel, which 4:2:0 chroma cannot hold.
        let camera = camera_frame();
        let decoded = decode(
            &encode_jpeg(&camera, 640, 480, 3, 95).expect("camera"),
            "camera",
        )
        .expect("decode camera");
        let mean = decoded
            .pixels
            .iter()
            .zip(&camera)
            .map(|(a, b)| f64::from(a.abs_diff(*b)))
            .sum::<f64>()
            / camera.len() as f64;
        assert!(mean < 4.0, "mean error {mean}");
        assert!(mean > 0.0, "lossy");
        let gray = encode_jpeg(&[128u8; 16 * 8], 16, 8, 1, 90).expect("gray");
        assert_eq!(jpeg_shape(&gray), Some((16, 8, 1)));
        assert!(encode_jpeg(&[0u8; 16 * 8 * 4], 16, 8, 4, 90).is_err());
        // Cut inside a segment, or no SOF at all: no size, no panic.
        for cut in [3, 4, 6, 20] {
            assert_eq!(jpeg_shape(&jpeg[..cut]), None, "cut at {cut}");
        }
        assert_eq!(jpeg_shape(&[0xFF, 0xD8, 0xFF, 0xD9]), None);
        let png = encode_png(&pixels, 16, 8, 3).expect("png");
        assert_eq!(png_shape(&png), Some((16, 8, 3)));
        assert_eq!(png_shape(&png[..20]), None);
    }

    #[test]
    fn each_format_keeps_or_encodes_as_it_says() {
        let pixels = gradient();
        let png = encode_png(&pixels, 16, 8, 3).expect("png");
        let jpeg = encode_jpeg(&pixels, 16, 8, 3, 80).expect("jpeg");
        let called = std::cell::Cell::new(0);
        let frame = || -> Result<Frame> {
            called.set(called.get() + 1);
            Ok(frame_of(&pixels, 16, 8))
        };
        let store = |format: FrameFormat, compressed: Option<&[u8]>, shape| {
            format.store(compressed, shape, frame).expect("store")
        };
        let full = (16, 8, 3);
        // Kept as they are: no pixels made.
        assert_eq!(store(FrameFormat::Png, Some(&png), full), png);
        assert_eq!(store(FrameFormat::Source(95), Some(&png), full), png);
        assert_eq!(store(FrameFormat::Source(95), Some(&jpeg), full), jpeg);
        assert_eq!(called.get(), 0);
        // Encoded from the pixels.
        assert_eq!(store(FrameFormat::Png, Some(&jpeg), full), png);
        assert_eq!(store(FrameFormat::Png, None, full), png);
        assert_eq!(store(FrameFormat::Png, Some(&png), (16, 8, 4)), png);
        let again = store(FrameFormat::Jpeg(80), Some(&jpeg), full);
        assert_eq!(again, jpeg, "jpeg always encodes, deterministically");
        assert!(is_jpeg(&store(
            FrameFormat::Source(80),
            Some(&jpeg),
            (8, 4, 3)
        )));
        assert!(is_png(&store(FrameFormat::Source(80), None, full)));
        assert!(is_png(&store(
            FrameFormat::Source(80),
            Some(&png),
            (8, 4, 3)
        )));
        assert_eq!(called.get(), 7);
        assert_eq!(
            FrameFormat::like(&jpeg),
            FrameFormat::Jpeg(DEFAULT_JPEG_QUALITY)
        );
        assert_eq!(FrameFormat::like(&png), FrameFormat::Png);
        let edited = FrameFormat::encode_like(&jpeg, &pixels, full).expect("encode");
        assert!(is_jpeg(&edited));
        assert!(is_png(
            &FrameFormat::encode_like(&png, &pixels, full).expect("encode")
        ));
    }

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
