//! Encoding: an episode's frames piped to `ffmpeg` as raw RGB, one mp4 per episode, and the episodes
//! of one LeRobot video file joined by FFmpeg's concat demuxer without re-encoding (as LeRobot does).

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde::{Deserialize, Serialize};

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

/// What writes a process's stdin.
type Feed<'a> = Box<dyn FnOnce(&mut dyn Write) -> Result<()> + Send + 'a>;

/// Runs `command`, feeding `input` to its stdin; an error names `file` and carries the
/// end of FFmpeg's log.
fn run_ffmpeg(command: &mut Command, file: &Path, input: Option<Feed<'_>>) -> Result<()> {
    let mut child = command
        .stdin(if input.is_some() {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| Error::io(file, e))?;
    let stdin = child.stdin.take();
    let stderr = child.stderr.take();
    let (fed, log) = std::thread::scope(|scope| {
        let log = scope.spawn(|| {
            let mut text = String::new();
            if let Some(mut stderr) = stderr {
                let _ = stderr.read_to_string(&mut text);
            }
            text
        });
        let fed = match (input, stdin) {
            (Some(feed), Some(mut stdin)) => feed(&mut stdin),
            _ => Ok(()),
        };
        (fed, log.join().unwrap_or_default())
    });
    let status = child.wait().map_err(|e| Error::io(file, e))?;
    if !status.success() {
        let tail: Vec<&str> = log.lines().rev().take(8).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        return Err(Error::format(
            file,
            format!("ffmpeg failed ({status}): {}", tail.join(" | ")),
        ));
    }
    fed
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

/// Encodes `frames` (PNG, RGB, `width` x `height`) at `fps` into the mp4 `out`.
pub fn encode_episode(
    frames: &[Vec<u8>],
    (width, height): (u32, u32),
    fps: u32,
    settings: &VideoSettings,
    out: &Path,
) -> Result<()> {
    let tools = Tools::get(out)?;
    let mut command = Command::new(&tools.ffmpeg);
    command.args(["-hide_banner", "-nostdin", "-loglevel", "error"]);
    command.args(["-f", "rawvideo", "-pix_fmt", "rgb24"]);
    command.arg("-s").arg(format!("{width}x{height}"));
    command.arg("-framerate").arg(fps.to_string());
    command.args(["-i", "pipe:0", "-c:v", &settings.codec]);
    command.args(["-pix_fmt", &settings.pix_fmt]);
    command.arg("-g").arg(settings.g.to_string());
    command.arg("-crf").arg(settings.crf.to_string());
    if let Some(preset) = &settings.preset {
        command.args(["-preset", preset]);
    }
    command.args(BITEXACT).args(["-f", "mp4", "-y"]).arg(out);
    let feed = move |stdin: &mut dyn Write| -> Result<()> {
        for (i, png) in frames.iter().enumerate() {
            let frame = decode(png, &format!("{}, frame {i}", out.display()))?;
            if (frame.width, frame.height, frame.channels) != (width, height, 3) {
                return Err(Error::invalid(
                    out.display().to_string(),
                    format!(
                        "frame {i} is {}x{}x{}, not {width}x{height}x3",
                        frame.width, frame.height, frame.channels
                    ),
                ));
            }
            // A closed pipe means ffmpeg stopped: its status says why.
            if stdin.write_all(&frame.pixels).is_err() {
                break;
            }
        }
        Ok(())
    };
    run_ffmpeg(&mut command, out, Some(Box::new(feed)))
}

/// Joins the mp4 `parts` (same stream parameters) into `out` without re-encoding.
pub fn concat(parts: &[PathBuf], out: &Path) -> Result<()> {
    let tools = Tools::get(out)?;
    let list = out.with_extension("concat.txt");
    let mut text = String::new();
    for part in parts {
        let path = std::path::absolute(part).map_err(|e| Error::io(part, e))?;
        let quoted = path.display().to_string().replace('\'', r"'\''");
        text.push_str(&format!("file '{quoted}'\n"));
    }
    std::fs::write(&list, text).map_err(|e| Error::io(&list, e))?;
    let mut command = Command::new(&tools.ffmpeg);
    command.args(["-hide_banner", "-nostdin", "-loglevel", "error"]);
    command
        .args(["-f", "concat", "-safe", "0", "-i"])
        .arg(&list);
    command.args(["-map", "0:v", "-c", "copy"]);
    command.args(BITEXACT).args(["-f", "mp4", "-y"]).arg(out);
    let result = run_ffmpeg(&mut command, out, None);
    std::fs::remove_file(&list).map_err(|e| Error::io(&list, e))?;
    result
}
