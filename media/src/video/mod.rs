//! Video through FFmpeg's command-line tools (`ffmpeg`, `ffprobe`), driven over pipes: frames are
//! decoded to RGB at the timestamps a LeRobot dataset gives, streamed, one frame in memory at a time.
//! Driving the binaries needs no bindings (Debian's `ffmpeg` package decodes AV1 with dav1d, H.264
//! and HEVC), builds nothing and runs any FFmpeg from 5.1 on.

mod decode;
mod encode;
mod process;
mod tools;

pub use decode::{frame_times, frames_at, FrameStream, VideoCursor};
pub use encode::{StreamEncoder, VideoSettings};
pub use tools::{probe, Tools, VideoInfo};

/// LeRobot's default `tolerance_s`: a decoded frame must lie this close to the time asked for.
pub const DEFAULT_TOLERANCE_S: f64 = 1e-4;
