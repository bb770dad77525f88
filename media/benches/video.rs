//! Times dpdata's video decode and encode and prints JSON. Decode: every frame of a file to RGB,
//! each dropped after its first byte is read (as a loader passes frames on), by libdav1d in the
//! process where it covers the file, else through `ffmpeg` (`DPDATA_VIDEO_DECODER=ffmpeg` forces
//! the pipe). Encode: those frames into one mp4 with the default settings (libsvtav1, yuv420p, g 2,
//! crf 30). `bench/video.py` runs it beside PyAV on the same file and frames and prints the ratios.
//!
//! `cargo bench -p dpdata-media --bench video -- FILE WIDTH HEIGHT FPS`

use std::time::Instant;

use dpdata_media::images::encode_png;
use dpdata_media::video::{Decoder, FrameStream, StreamEncoder, VideoSettings};

fn main() -> dpdata_media::Result<()> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let [file, width, height, fps] = args.as_slice() else {
        eprintln!("usage: video FILE WIDTH HEIGHT FPS");
        std::process::exit(2);
    };
    let number = |text: &str| -> u32 { text.parse().expect("a number") };
    let (width, height, fps) = (number(width), number(height), number(fps));
    let file = std::path::Path::new(file);

    let started = Instant::now();
    let mut stream = FrameStream::open(file, 0.0, width, height)?;
    let decoder = match stream.decoder() {
        Decoder::Dav1d => "libdav1d",
        Decoder::Ffmpeg => "ffmpeg",
    };
    let (mut decoded, mut first_bytes) = (0usize, 0u64);
    while let Some((_, pixels)) = stream.next_frame()? {
        decoded += 1;
        first_bytes += u64::from(pixels[0]);
    }
    let decode_s = started.elapsed().as_secs_f64();

    // The frames again, kept for the encoder (not timed).
    let mut stream = FrameStream::open(file, 0.0, width, height)?;
    let mut frames = Vec::with_capacity(decoded);
    while let Some((_, pixels)) = stream.next_frame()? {
        frames.push(pixels);
    }

    // The writer encodes from PNG frames (how episodes hold them); PNG encoding is not timed.
    let pngs: Vec<Vec<u8>> = frames
        .iter()
        .map(|p| encode_png(p, width, height, 3))
        .collect::<dpdata_media::Result<_>>()?;
    let out = std::env::temp_dir().join(format!("dpdata-video-bench-{}.mp4", std::process::id()));
    let started = Instant::now();
    let mut encoder = StreamEncoder::start(&out, (width, height), fps, &VideoSettings::default())?;
    encoder.push(&pngs)?;
    encoder.finish()?;
    let encode_s = started.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(&out);
    println!(
        "{{\"frames\": {decoded}, \"decoder\": \"{decoder}\", \"first_bytes\": {first_bytes}, \
         \"decode_s\": {decode_s:.4}, \"encode_s\": {encode_s:.4}}}"
    );
    Ok(())
}
