//! Times PNG encoding of camera frames at each compression setting the image crate offers and
//! prints the mean time and size of a frame, so the one dpdata uses ([`encode_png`]: fast, adaptive
//! filter) is chosen by measurement. The frames are the JPEGs given, decoded and resized by dpdata's
//! own resizer to 96x96 and 224x224, and also kept at their own size. `bench/rig.py` runs it on the
//! rig's camera frames.
//!
//! `cargo bench -p dpdata-media --bench png_levels -- JPEG...`
//!
//! [`encode_png`]: dpdata_media::images::encode_png

use std::time::Instant;

use dpdata_media::images::{decode, encode_png, resize_rgb};
use image::codecs::png::{CompressionType as Compression, FilterType as Filter, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

fn main() -> dpdata_media::Result<()> {
    let files: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if files.is_empty() {
        eprintln!("usage: png_levels JPEG...");
        std::process::exit(2);
    }
    let mut frames = Vec::new();
    for file in &files {
        let bytes = std::fs::read(file).map_err(|e| dpdata_media::Error::io(file, e))?;
        frames.push(decode(&bytes, file)?);
    }
    let (width, height) = (frames[0].width, frames[0].height);
    let settings = [
        (
            "fast, adaptive (dpdata)",
            Compression::Fast,
            Filter::Adaptive,
        ),
        ("fast, sub", Compression::Fast, Filter::Sub),
        ("level 1, adaptive", Compression::Level(1), Filter::Adaptive),
        ("level 3, adaptive", Compression::Level(3), Filter::Adaptive),
        ("level 6, adaptive", Compression::Default, Filter::Adaptive),
        ("level 9, adaptive", Compression::Level(9), Filter::Adaptive),
        ("uncompressed", Compression::Uncompressed, Filter::NoFilter),
    ];
    for size in [(96, 96), (224, 224), (width, height)] {
        let pixels = frames
            .iter()
            .map(|f| resize_rgb(&f.pixels, (f.width, f.height), size))
            .collect::<dpdata_media::Result<Vec<_>>>()?;
        println!("{} frames of {}x{}:", pixels.len(), size.0, size.1);
        for (name, compression, filter) in settings {
            let started = Instant::now();
            let mut bytes = 0;
            for frame in &pixels {
                bytes += png(frame, size, compression, filter)?.len();
            }
            let per_frame = started.elapsed().as_secs_f64() * 1e3 / pixels.len() as f64;
            println!(
                "  {name:24} {per_frame:7.2} ms  {:8.1} KB",
                bytes as f64 / pixels.len() as f64 / 1e3
            );
        }
        // What dpdata writes is the first row's setting.
        let (_, compression, filter) = settings[0];
        let ours = encode_png(&pixels[0], size.0, size.1, 3)?;
        assert_eq!(ours, png(&pixels[0], size, compression, filter)?);
    }
    Ok(())
}

/// One RGB frame as PNG at a compression and filter.
fn png(
    pixels: &[u8],
    (width, height): (u32, u32),
    compression: Compression,
    filter: Filter,
) -> dpdata_media::Result<Vec<u8>> {
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, compression, filter)
        .write_image(pixels, width, height, ExtendedColorType::Rgb8)
        .map_err(|error| dpdata_media::Error::Image {
            context: format!("{width}x{height} frame, {compression:?}"),
            error,
        })?;
    Ok(out)
}
