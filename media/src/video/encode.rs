//! Encoding: a LeRobot video file's episodes piped to one `ffmpeg` as raw RGB frames, one after the
//! other.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{ChildStdin, Command, Stdio};

use serde::{Deserialize, Serialize};

use super::process::{LogTail, Process};
use super::Tools;
use crate::images::decode;
use crate::{Error, Result};

/// How camera features are encoded when a dataset stores them as video (`[output.video]`).
/// LeRobot's defaults: SVT-AV1, `yuv420p`, a key frame every 2 frames, CRF 30.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VideoSettings {
    /// FFmpeg encoder (`libsvtav1`, `libaom-av1`, `libx264`, ...).
    pub codec: String,
    /// Pixel format of the stream.
    pub pix_fmt: String,
    /// Key frame interval (`-g`): a small one makes random access cheap.
    pub g: u32,
    /// Constant rate factor (`-crf`).
    pub crf: u32,
    /// Encoder preset (`-preset`), when the encoder has one.
    pub preset: Option<String>,
    /// A video file takes episodes until it reaches this size (LeRobot's `video_files_size_in_mb`).
    pub file_size_mb: u64,
}

impl Default for VideoSettings {
    fn default() -> Self {
        VideoSettings {
            codec: "libsvtav1".into(),
            pix_fmt: "yuv420p".into(),
            g: 2,
            crf: 30,
            preset: Some("12".into()),
            file_size_mb: 200,
        }
    }
}

/// The flags that keep FFmpeg's version and the time out of the file, so a rerun writes the same bytes.
const BITEXACT: [&str; 6] = [
    "-fflags",
    "+bitexact",
    "-flags:v",
    "+bitexact",
    "-map_metadata",
    "-1",
];

/// An `ffmpeg` encoding RGB frames from its stdin into one mp4, episode after episode: one process
/// (and one encoder start) per file, and every episode at exactly its frame count over fps.
pub struct StreamEncoder {
    out: PathBuf,
    size: (u32, u32),
    process: Process,
    stdin: Option<ChildStdin>,
}

impl StreamEncoder {
    /// Starts encoding `size` (width, height) frames at `fps` into `out`.
    pub fn start(
        out: &Path,
        size: (u32, u32),
        fps: u32,
        settings: &VideoSettings,
    ) -> Result<StreamEncoder> {
        let tools = Tools::get(out)?;
        let mut command = Command::new(&tools.ffmpeg);
        command.args(["-hide_banner", "-nostdin", "-loglevel", "error"]);
        command.args(["-f", "rawvideo", "-pix_fmt", "rgb24"]);
        command.arg("-s").arg(format!("{}x{}", size.0, size.1));
        command.arg("-framerate").arg(fps.to_string());
        command.args(["-i", "pipe:0", "-c:v", &settings.codec]);
        command.args(["-pix_fmt", &settings.pix_fmt]);
        command.arg("-g").arg(settings.g.to_string());
        command.arg("-crf").arg(settings.crf.to_string());
        if let Some(preset) = &settings.preset {
            command.args(["-preset", preset]);
        }
        command.args(BITEXACT).args(["-f", "mp4", "-y"]).arg(out);
        command.stdin(Stdio::piped()).stdout(Stdio::null());
        let (process, stdin, _) = Process::spawn(&mut command, (&tools.ffmpeg, out), |stderr| {
            let mut kept = LogTail::default();
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                kept.push(&line);
            }
            kept
        })?;
        Ok(StreamEncoder {
            out: out.to_path_buf(),
            size,
            process,
            stdin,
        })
    }

    /// Appends `frames` (PNG, RGB at the encoder's size).
    pub fn push(&mut self, frames: &[Vec<u8>]) -> Result<()> {
        let (width, height) = self.size;
        for (i, png) in frames.iter().enumerate() {
            let frame = decode(png, &format!("{}, frame {i}", self.out.display()))?;
            if (frame.width, frame.height, frame.channels) != (width, height, 3) {
                return Err(Error::invalid(
                    self.out.display().to_string(),
                    format!(
                        "frame {i} is {}x{}x{}, not {width}x{height}x3",
                        frame.width, frame.height, frame.channels
                    ),
                ));
            }
            let written = self
                .stdin
                .as_mut()
                .map(|stdin| stdin.write_all(&frame.pixels));
            if !matches!(written, Some(Ok(()))) {
                // ffmpeg stopped: its status says why.
                return Err(self.failure());
            }
        }
        Ok(())
    }

    /// Bytes of the file so far.
    pub fn bytes(&self) -> u64 {
        std::fs::metadata(&self.out).map_or(0, |m| m.len())
    }

    /// Ends the stream and waits for the file.
    pub fn finish(mut self) -> Result<()> {
        drop(self.stdin.take());
        self.process.wait()
    }

    /// Why ffmpeg stopped taking frames: its status and log, once its input is closed.
    fn failure(&mut self) -> Error {
        drop(self.stdin.take());
        match self.process.wait() {
            Err(e) => e,
            Ok(()) => self.process.failure("ffmpeg stopped taking frames"),
        }
    }
}
