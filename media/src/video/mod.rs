//! Video: frames decoded to RGB at the timestamps a LeRobot dataset gives, streamed, one frame in
//! memory at a time, and encoded to mp4. AV1 (what LeRobot writes) is decoded in the process by
//! libdav1d, opened at run time ([`dav1d`]), from an MP4 sample table of our own reading ([`mp4`]);
//! every other file, and encoding, goes through FFmpeg's command-line tools (`ffmpeg`, `ffprobe`)
//! over pipes, which need no bindings (Debian's `ffmpeg` package decodes AV1 with dav1d, H.264 and
//! HEVC), build nothing and run any FFmpeg from 5.1 on.

mod dav1d;
mod decode;
mod encode;
mod mp4;
mod process;
mod tools;
mod yuv;

pub use decode::{decoder_for, frame_times, frames_at, Decoder, FrameStream, VideoCursor};
pub use encode::{StreamEncoder, VideoSettings};
pub use tools::{probe, Tools, VideoInfo};

/// LeRobot's default `tolerance_s`: a decoded frame must lie this close to the time asked for.
pub const DEFAULT_TOLERANCE_S: f64 = 1e-4;
