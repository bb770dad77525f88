//! Decoding to RGB in presentation order: AV1 in the process by libdav1d where it covers the file
//! ([`super::dav1d`]), otherwise `ffmpeg` writing RGB frames to a pipe while its `showinfo` filter
//! logs each frame's time, which pairs with the frame of the same rank. Both give the same pixels
//! and times (the tests compare them).

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{ChildStdout, Command, Stdio};
use std::sync::mpsc::{Receiver, Sender};

use super::dav1d::{Av1Stream, Plan};
use super::process::{LogTail, Process};
use super::Tools;
use crate::{Error, Result};

/// One decoded frame's size and time, from its `showinfo` line.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FrameInfo {
    time: f64,
    width: u32,
    height: u32,
}

/// Which decoder a [`FrameStream`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decoder {
    /// libdav1d in the process.
    Dav1d,
    /// An `ffmpeg` child process over a pipe.
    Ffmpeg,
}

/// The decoder [`FrameStream::open`] picks for `file` at `width` x `height`, described for a
/// report: `libdav1d <version>`, or `ffmpeg` with why the process does not decode it.
pub fn decoder_for(file: &Path, width: u32, height: u32) -> Result<(Decoder, String)> {
    Ok(match Plan::new(file, 0.0, Some((width, height)))? {
        Ok(plan) => (Decoder::Dav1d, plan.decoder_name()),
        Err(why) => (Decoder::Ffmpeg, format!("ffmpeg ({})", why.0)),
    })
}

/// The decoded frames of one video file from a time on, in presentation order. Dropping it stops
/// the decoder.
pub struct FrameStream(Source);

enum Source {
    Dav1d(Av1Stream),
    Ffmpeg(Pipe),
}

impl FrameStream {
    /// Starts decoding `file`'s first video stream at the key frame at or before `start_s`
    /// (seconds, the file's own times), as `width` x `height` RGB: in the process when libdav1d
    /// covers the file, else through `ffmpeg` (`DPDATA_VIDEO_DECODER=ffmpeg` always takes
    /// `ffmpeg`).
    pub fn open(file: &Path, start_s: f64, width: u32, height: u32) -> Result<FrameStream> {
        Ok(FrameStream(
            match Av1Stream::open(file, start_s, Some((width, height)))? {
                Ok(stream) => Source::Dav1d(stream),
                Err(_) => Source::Ffmpeg(Pipe::open(file, start_s, width, height)?),
            },
        ))
    }

    /// [`FrameStream::open`] with the decoder chosen: `Decoder::Dav1d` on a file the process does
    /// not cover is an error that says why.
    pub fn open_with(
        decoder: Decoder,
        file: &Path,
        start_s: f64,
        width: u32,
        height: u32,
    ) -> Result<FrameStream> {
        Ok(FrameStream(match decoder {
            Decoder::Ffmpeg => Source::Ffmpeg(Pipe::open(file, start_s, width, height)?),
            Decoder::Dav1d => match Av1Stream::open(file, start_s, Some((width, height)))? {
                Ok(stream) => Source::Dav1d(stream),
                Err(why) => {
                    return Err(Error::format(
                        file,
                        format!("libdav1d does not decode it in the process: {}", why.0),
                    ))
                }
            },
        }))
    }

    /// The decoder reading the file.
    pub fn decoder(&self) -> Decoder {
        match self.0 {
            Source::Dav1d(_) => Decoder::Dav1d,
            Source::Ffmpeg(_) => Decoder::Ffmpeg,
        }
    }

    /// The next frame: its time (seconds) and RGB pixels; `None` at the end of the stream.
    pub fn next_frame(&mut self) -> Result<Option<(f64, Vec<u8>)>> {
        match &mut self.0 {
            Source::Dav1d(stream) => stream.next_frame(),
            Source::Ffmpeg(pipe) => pipe.next_frame(),
        }
    }
}

/// The frames as they come out of `ffmpeg`. Dropping it stops the process.
struct Pipe {
    file: PathBuf,
    process: Process,
    stdout: BufReader<ChildStdout>,
    frames: Receiver<FrameInfo>,
    size: (u32, u32),
}

impl Pipe {
    fn open(file: &Path, start_s: f64, width: u32, height: u32) -> Result<Pipe> {
        let tools = Tools::get(file)?;
        let mut command = decoding(&tools.ffmpeg, file, start_s)?;
        command.args(["-f", "rawvideo", "-pix_fmt", "rgb24", "pipe:1"]);
        command.stdin(Stdio::null()).stdout(Stdio::piped());
        let (sender, frames) = std::sync::mpsc::channel();
        let (process, _, stdout) =
            Process::spawn(&mut command, (&tools.ffmpeg, file), move |stderr| {
                read_log(stderr, sender)
            })?;
        let Some(stdout) = stdout else {
            return Err(Error::format(
                file,
                "ffmpeg started without its output pipe",
            ));
        };
        Ok(Pipe {
            file: file.to_path_buf(),
            process,
            stdout: BufReader::with_capacity(1 << 20, stdout),
            frames,
            size: (width, height),
        })
    }

    /// The next frame: its time (seconds) and RGB pixels; `None` at the end of the stream.
    pub fn next_frame(&mut self) -> Result<Option<(f64, Vec<u8>)>> {
        let (width, height) = self.size;
        let mut pixels = vec![0u8; width as usize * height as usize * 3];
        let mut filled = 0;
        while filled < pixels.len() {
            match self.stdout.read(&mut pixels[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(Error::io(&self.file, e)),
            }
        }
        if filled == 0 {
            return self.process.wait().map(|()| None);
        }
        let Ok(info) = self.frames.recv() else {
            return Err(self.process.failure("ffmpeg gave a frame without its time"));
        };
        if (info.width, info.height) != (width, height) {
            return Err(Error::format(
                &self.file,
                format!(
                    "its frames are {}x{}, the feature's shape says {width}x{height}",
                    info.width, info.height
                ),
            ));
        }
        if filled < pixels.len() {
            return Err(self.process.failure("ffmpeg stopped within a frame"));
        }
        Ok(Some((info.time, pixels)))
    }
}

/// `ffmpeg` decoding `file`'s first video stream from the key frame at or before `start_s`, every
/// frame's time logged by `showinfo`; its output is the caller's to add.
fn decoding(ffmpeg: &Path, file: &Path, start_s: f64) -> Result<Command> {
    if !file.is_file() {
        return Err(Error::format(file, "the video file does not exist"));
    }
    let mut command = Command::new(ffmpeg);
    command.args(["-hide_banner", "-nostdin", "-nostats", "-loglevel", "info"]);
    command.args(["-copyts", "-noaccurate_seek"]);
    if start_s > 0.0 {
        command.arg("-ss").arg(format!("{start_s:.6}"));
    }
    command.arg("-i").arg(file);
    command.args([
        "-map",
        "0:v:0",
        "-vf",
        "showinfo=checksum=0",
        "-fps_mode",
        "passthrough",
    ]);
    Ok(command)
}

/// The time of every frame of `file`'s first video stream, each decoded once and thrown away, in
/// presentation order: what checks that every frame decodes need. In the process where libdav1d
/// covers the file, else by `ffmpeg` (no pixels leave it).
pub fn frame_times(file: &Path) -> Result<Vec<f64>> {
    if let Ok(mut stream) = Av1Stream::open(file, 0.0, None)? {
        let mut times = Vec::new();
        while let Some((time, _)) = stream.next_frame()? {
            times.push(time);
        }
        return Ok(times);
    }
    let tools = Tools::get(file)?;
    let mut command = decoding(&tools.ffmpeg, file, 0.0)?;
    command.args(["-f", "null", "-"]);
    command.stdin(Stdio::null()).stdout(Stdio::null());
    let (sender, frames) = std::sync::mpsc::channel();
    let (mut process, _, _) = Process::spawn(&mut command, (&tools.ffmpeg, file), move |stderr| {
        read_log(stderr, sender)
    })?;
    process.wait()?;
    Ok(frames.try_iter().map(|info| info.time).collect())
}

/// Reads ffmpeg's log: each `showinfo` frame line goes to `frames`; the last other lines are kept.
fn read_log(stderr: impl Read, frames: Sender<FrameInfo>) -> LogTail {
    let mut kept = LogTail::default();
    let mut time_base = None;
    for line in BufReader::new(stderr).lines() {
        let Ok(line) = line else { break };
        if let Some(base) = showinfo_time_base(&line) {
            time_base = Some(base);
            continue;
        }
        match time_base.and_then(|base| showinfo_frame(&line, base)) {
            Some(info) => {
                let _ = frames.send(info);
            }
            None if line.contains("Parsed_showinfo") => {}
            None => kept.push(&line),
        }
    }
    kept
}

/// The value after `key` in a log line.
fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let at = line.find(key)? + key.len();
    line[at..].split_whitespace().next()
}

/// The time base `showinfo` states before the first frame (`config in time_base: 1/15360, ...`).
fn showinfo_time_base(line: &str) -> Option<(i64, i64)> {
    if !line.contains("Parsed_showinfo") {
        return None;
    }
    let (num, den) = field(line, "config in time_base:")?
        .trim_end_matches(',')
        .split_once('/')?;
    Some((num.parse().ok()?, den.parse().ok()?)).filter(|(_, den)| *den != 0)
}

/// The time and size of a `showinfo` frame line (`... n:  3 pts: 3072 pts_time:0.2 ... s:8x6 ...`):
/// the time from the integer `pts` and the time base (`pts_time` has six digits only).
fn showinfo_frame(line: &str, (num, den): (i64, i64)) -> Option<FrameInfo> {
    if !line.contains("Parsed_showinfo") || !line.contains(" n:") {
        return None;
    }
    let value = |key: &str| field(line, key);
    let pts: i64 = value(" pts:")?.parse().ok()?;
    let time = (pts as f64) * (num as f64) / (den as f64);
    let (width, height) = value(" s:")?.split_once('x')?;
    Some(FrameInfo {
        time,
        width: width.parse().ok()?,
        height: height.parse().ok()?,
    })
}

/// How far ahead (seconds of video) a cursor decodes through frames nobody asked for rather than
/// start a new `ffmpeg` at a key frame (starting one costs about as much as decoding a few hundred
/// small frames).
const READ_AHEAD_S: f64 = 10.0;

/// A position in one video file's decoded frames: consecutive episodes of one file are read by one
/// `ffmpeg`, a jump back or far ahead starts another.
pub struct VideoCursor {
    file: PathBuf,
    size: (u32, u32),
    stream: FrameStream,
    /// The first frame not yet passed.
    current: Option<(f64, Vec<u8>)>,
    /// The time of the last frame passed.
    previous: Option<f64>,
}

impl VideoCursor {
    /// Starts at the key frame at or before `start_s`.
    pub fn open(file: &Path, start_s: f64, size: (u32, u32)) -> Result<VideoCursor> {
        let mut stream = FrameStream::open(file, start_s.max(0.0), size.0, size.1)?;
        let current = stream.next_frame()?;
        Ok(VideoCursor {
            file: file.to_path_buf(),
            size,
            stream,
            current,
            previous: None,
        })
    }

    /// Whether frames from `time_s` on, in `file`, can still come from this cursor, within
    /// [`READ_AHEAD_S`].
    pub fn reaches(&self, file: &Path, time_s: f64, size: (u32, u32)) -> bool {
        let behind = self.previous.is_some_and(|p| p >= time_s);
        let near = self
            .current
            .as_ref()
            .is_some_and(|(t, _)| time_s - t <= READ_AHEAD_S);
        self.file == file && self.size == size && !behind && near
    }

    /// The frames at `times` (seconds in the file, ascending): for each, the decoded frame within
    /// `tolerance_s` of it. A time with no such frame is an error that names `context`, the frame
    /// and the nearest decoded time.
    pub fn frames_at(
        &mut self,
        times: &[f64],
        tolerance_s: f64,
        context: &str,
    ) -> Result<Vec<Vec<u8>>> {
        let mut out = Vec::with_capacity(times.len());
        for (index, &time) in times.iter().enumerate() {
            // Past the frames before this time.
            while let Some((t, _)) = &self.current {
                if *t >= time - tolerance_s {
                    break;
                }
                self.previous = Some(*t);
                self.current = self.stream.next_frame()?;
            }
            match &self.current {
                Some((t, pixels)) if (t - time).abs() <= tolerance_s => out.push(pixels.clone()),
                found => {
                    let nearest = [self.previous, found.as_ref().map(|(t, _)| *t)]
                        .into_iter()
                        .flatten()
                        .min_by(|a, b| (a - time).abs().total_cmp(&(b - time).abs()));
                    let nearest = match nearest {
                        Some(t) => format!("the nearest decoded frame is at {t:.6} s"),
                        None => "no frame decodes".to_string(),
                    };
                    return Err(Error::format(
                        &self.file,
                        format!(
                            "{context}, frame {index}: no frame within {tolerance_s} s of {time:.6} s; {nearest}"
                        ),
                    ));
                }
            }
        }
        Ok(out)
    }
}

/// The RGB frames of `file` at `times` (see [`VideoCursor::frames_at`]), reusing `cursor` when it
/// can reach them and leaving it after the last one: only the frames from the key frame before the
/// first time to the last time are decoded.
pub fn frames_at(
    cursor: &mut Option<VideoCursor>,
    file: &Path,
    times: &[f64],
    size: (u32, u32),
    tolerance_s: f64,
    context: &str,
) -> Result<Vec<Vec<u8>>> {
    let Some(&first) = times.first() else {
        return Ok(Vec::new());
    };
    let mut open = match cursor.take() {
        Some(c) if c.reaches(file, first - tolerance_s, size) => c,
        _ => VideoCursor::open(file, first - tolerance_s, size)?,
    };
    let frames = open.frames_at(times, tolerance_s, context);
    *cursor = Some(open);
    frames
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn showinfo_lines_parse() {
        let line =
            "[Parsed_showinfo_0 @ 0x5581] n:   3 pts:   3072 pts_time:0.2     duration:   1024 \
                    duration_time:0.0666667 pos:  1234 fmt:gbrp sar:0/1 s:8x6 i:P iskey:0 type:B";
        let config = "[Parsed_showinfo_0 @ 0x5581] config in time_base: 1/15360, frame_rate: 15/1";
        assert_eq!(showinfo_time_base(config), Some((1, 15360)));
        assert_eq!(
            showinfo_frame(line, (1, 15360)),
            Some(FrameInfo {
                time: 0.2,
                width: 8,
                height: 6
            })
        );
        assert_eq!(showinfo_frame(config, (1, 15360)), None);
        assert_eq!(
            showinfo_frame("frame=  10 fps=0.0 q=-0.0", (1, 15360)),
            None
        );
    }
}
