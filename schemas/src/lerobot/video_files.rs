//! The video files of a LeRobot dataset being written (`images = "video"`): every camera feature's
//! episodes are piped, one after the other, into one `ffmpeg` per file (the cameras in parallel),
//! and a file is closed once it reaches the size limit. Each episode's place in its file
//! (`from_timestamp`, `to_timestamp`) is the frames before it over fps.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde_json::{json, Value};

use super::info::{expand_template, next_file_location};
use crate::episode::{DatasetSpec, FeatureShape};
use crate::frames::Frames;
use crate::{Error, Result};
use dpdata_media::video::{probe, StreamEncoder, VideoSettings};

/// LeRobot v3.0's video path template.
pub const VIDEO_PATH_V3: &str =
    "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";

/// Spilled frames are read back and piped this many at a time.
const SPILLED_FRAMES_PER_PUSH: usize = 32;

/// Where one episode's frames of one camera went.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoPlace {
    /// The file's chunk folder.
    pub chunk_index: usize,
    /// The file.
    pub file_index: usize,
    /// Seconds into the file of the episode's first frame.
    pub from_timestamp: f64,
    /// Seconds into the file after its last frame.
    pub to_timestamp: f64,
}

/// One camera's file being filled.
struct OpenVideo {
    name: String,
    /// Its place among the spec's features (and an episode's columns).
    feature: usize,
    size: (u32, u32),
    location: (usize, usize),
    /// The encoder of the file being filled.
    encoder: Option<StreamEncoder>,
    /// Frames in this file so far.
    frames: usize,
    /// The first file written, probed for `info.json`.
    first: Option<PathBuf>,
}

/// Every camera's video files.
pub struct VideoFiles {
    root: PathBuf,
    settings: VideoSettings,
    fps: u32,
    cameras: Vec<OpenVideo>,
}

impl VideoFiles {
    /// The video files of `spec`'s image features under `root`.
    pub fn new(root: &Path, spec: &DatasetSpec, settings: VideoSettings) -> VideoFiles {
        let cameras = spec
            .features
            .iter()
            .enumerate()
            .filter_map(|(feature, f)| match f.shape {
                FeatureShape::Image { height, width, .. } => Some(OpenVideo {
                    name: f.name.clone(),
                    feature,
                    size: (width, height),
                    location: (0, 0),
                    encoder: None,
                    frames: 0,
                    first: None,
                }),
                FeatureShape::Vector { .. } => None,
            })
            .collect();
        VideoFiles {
            root: root.to_path_buf(),
            settings,
            fps: spec.fps,
            cameras,
        }
    }

    /// Whether feature `index` of the spec is stored as video.
    pub fn holds(&self, index: usize) -> bool {
        self.cameras.iter().any(|c| c.feature == index)
    }

    /// The camera features' names, in spec order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.cameras.iter().map(|c| c.name.as_str())
    }

    /// Appends an episode's camera frames to each camera's file (the cameras in parallel); gives its
    /// place in each. `frames_of` gives the frames of an image feature by its index in the spec.
    pub fn append<'a>(
        &mut self,
        frames_of: &(dyn Fn(usize) -> Option<Frames<'a>> + Sync),
    ) -> Result<Vec<VideoPlace>> {
        let limit = self.settings.file_size_mb.saturating_mul(1024 * 1024);
        let (root, settings, fps) = (&self.root, &self.settings, self.fps);
        self.cameras
            .par_iter_mut()
            .map(|camera| {
                let Some(frames) = frames_of(camera.feature) else {
                    return Err(Error::invalid(
                        "episode",
                        format!("feature `{}` is not an image column", camera.name),
                    ));
                };
                let encoder = match &mut camera.encoder {
                    Some(encoder) => encoder,
                    None => {
                        let path = file_path(root, camera);
                        if let Some(parent) = path.parent() {
                            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
                        }
                        camera.first.get_or_insert(path.clone());
                        camera.encoder.insert(StreamEncoder::start(
                            &path,
                            camera.size,
                            fps,
                            settings,
                        )?)
                    }
                };
                match frames {
                    Frames::Held(frames) => encoder.push(frames)?,
                    Frames::Spilled(..) => {
                        for start in (0..frames.len()).step_by(SPILLED_FRAMES_PER_PUSH) {
                            let end = (start + SPILLED_FRAMES_PER_PUSH).min(frames.len());
                            encoder.push(&frames.to_vecs(start..end)?)?;
                        }
                    }
                }
                let place = VideoPlace {
                    chunk_index: camera.location.0,
                    file_index: camera.location.1,
                    from_timestamp: camera.frames as f64 / f64::from(fps),
                    to_timestamp: (camera.frames + frames.len()) as f64 / f64::from(fps),
                };
                camera.frames += frames.len();
                if encoder.bytes() >= limit {
                    close(camera)?;
                }
                Ok(place)
            })
            .collect()
    }

    /// Writes every camera's last file; gives each camera's `info` block for `info.json`, read back
    /// from its first file's stream.
    pub fn finish(mut self) -> Result<Vec<(String, Value)>> {
        let mut infos = Vec::new();
        for camera in &mut self.cameras {
            close(camera)?;
            let Some(first) = &camera.first else {
                continue;
            };
            let stream = probe(first)?;
            infos.push((
                camera.name.clone(),
                json!({
                    "video.height": stream.height,
                    "video.width": stream.width,
                    "video.codec": stream.codec,
                    "video.pix_fmt": stream.pix_fmt,
                    "video.is_depth_map": false,
                    "video.fps": stream.fps,
                    "video.channels": 3,
                    "video.g": self.settings.g,
                    "video.crf": self.settings.crf,
                    "has_audio": false,
                }),
            ));
        }
        Ok(infos)
    }
}

/// The path of `camera`'s current file.
fn file_path(root: &Path, camera: &OpenVideo) -> PathBuf {
    let (chunk_index, file_index) = camera.location;
    root.join(
        expand_template(
            VIDEO_PATH_V3,
            &[("chunk_index", chunk_index), ("file_index", file_index)],
        )
        .replace("{video_key}", &camera.name),
    )
}

/// Ends `camera`'s current file (when it has one) and moves to the next.
fn close(camera: &mut OpenVideo) -> Result<()> {
    let Some(encoder) = camera.encoder.take() else {
        return Ok(());
    };
    encoder.finish()?;
    camera.frames = 0;
    camera.location = next_file_location(camera.location);
    Ok(())
}
