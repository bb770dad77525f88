//! Finding FFmpeg's binaries, and what `ffprobe` says of a video file's first video stream.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use serde_json::Value;

use crate::{Error, Result};

/// The FFmpeg binaries: `DPDATA_FFMPEG` (the `ffmpeg` path, `ffprobe` beside it), else `PATH`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tools {
    /// `ffmpeg`.
    pub ffmpeg: PathBuf,
    /// `ffprobe`.
    pub ffprobe: PathBuf,
}

impl Tools {
    /// The binaries, looked up once; `context` names what needs them in the error.
    pub fn get(context: &Path) -> Result<&'static Tools> {
        static TOOLS: OnceLock<Option<Tools>> = OnceLock::new();
        TOOLS.get_or_init(Tools::find).as_ref().ok_or_else(|| {
            Error::format(
                context,
                "video needs FFmpeg's `ffmpeg` and `ffprobe` (Debian: apt-get install ffmpeg), \
                 on PATH or named by DPDATA_FFMPEG",
            )
        })
    }

    fn find() -> Option<Tools> {
        if let Some(ffmpeg) = std::env::var_os("DPDATA_FFMPEG").map(PathBuf::from) {
            let ffprobe = ffmpeg.with_file_name("ffprobe");
            return (ffmpeg.is_file() && ffprobe.is_file()).then_some(Tools { ffmpeg, ffprobe });
        }
        let on_path = |name: &str| {
            std::env::split_paths(&std::env::var_os("PATH")?)
                .map(|dir| dir.join(name))
                .find(|p| p.is_file())
        };
        Some(Tools {
            ffmpeg: on_path("ffmpeg")?,
            ffprobe: on_path("ffprobe")?,
        })
    }
}

/// A video stream as `ffprobe` reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoInfo {
    /// `codec_name` (`av1`, `h264`, `hevc`, ...).
    pub codec: String,
    /// `pix_fmt` (`yuv420p`, ...).
    pub pix_fmt: String,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `avg_frame_rate` as a number.
    pub fps: f64,
    /// The file's duration in seconds (the container's).
    pub duration_s: f64,
    /// The file's size in bytes.
    pub bytes: u64,
}

/// Probes the first video stream of `file`.
pub fn probe(file: &Path) -> Result<VideoInfo> {
    let tools = Tools::get(file)?;
    let output = Command::new(&tools.ffprobe)
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .arg("stream=codec_name,pix_fmt,width,height,avg_frame_rate:format=duration,size")
        .args(["-of", "json"])
        .arg(file)
        .output()
        .map_err(|e| Error::io(&tools.ffprobe, e))?;
    if !output.status.success() {
        return Err(Error::format(
            file,
            format!(
                "ffprobe cannot read it: {}",
                String::from_utf8_lossy(&output.stderr).trim()
            ),
        ));
    }
    let value: Value = serde_json::from_slice(&output.stdout).map_err(|e| Error::json(file, e))?;
    let stream = value
        .get("streams")
        .and_then(|s| s.get(0))
        .ok_or_else(|| Error::format(file, "holds no video stream"))?;
    let text = |v: Option<&Value>| v.and_then(Value::as_str).unwrap_or_default().to_string();
    let number = |v: Option<&Value>| {
        v.and_then(|v| v.as_f64().or_else(|| v.as_str()?.parse().ok()))
            .unwrap_or(0.0)
    };
    let dimension = |key: &str| {
        stream
            .get(key)
            .and_then(Value::as_u64)
            .and_then(|v| u32::try_from(v).ok())
            .ok_or_else(|| Error::format(file, format!("its video stream has no {key}")))
    };
    let format = value.get("format");
    Ok(VideoInfo {
        codec: text(stream.get("codec_name")),
        pix_fmt: text(stream.get("pix_fmt")),
        width: dimension("width")?,
        height: dimension("height")?,
        fps: frame_rate(&text(stream.get("avg_frame_rate"))),
        duration_s: number(format.and_then(|f| f.get("duration"))),
        bytes: number(format.and_then(|f| f.get("size"))) as u64,
    })
}

/// `30000/1001` or `15` as frames per second (0 when unknown).
fn frame_rate(text: &str) -> f64 {
    match text.split_once('/') {
        Some((n, d)) => match (n.parse::<f64>(), d.parse::<f64>()) {
            (Ok(n), Ok(d)) if d != 0.0 => n / d,
            _ => 0.0,
        },
        None => text.parse().unwrap_or(0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::frame_rate;

    #[test]
    fn frame_rates_parse() {
        assert_eq!(frame_rate("15/1"), 15.0);
        assert!((frame_rate("30000/1001") - 29.97).abs() < 1e-3);
        assert_eq!(frame_rate("0/0"), 0.0);
        assert_eq!(frame_rate("10"), 10.0);
    }
}
