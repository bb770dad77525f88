//! The video files of a LeRobot dataset being written (`images = "video"`): every camera feature's
//! episodes are encoded one mp4 each (a batch in parallel), appended to the feature's current file
//! until it reaches the size limit, then joined into `videos/<feature>/chunk-XXX/file-YYY.mp4`
//! without re-encoding. Each episode's place in its file (`from_timestamp`, `to_timestamp`) is the
//! duration of the episodes before it.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde_json::{json, Value};

use super::info::{expand_template, next_file_location};
use crate::episode::{Column, DatasetSpec, Episode, FeatureShape};
use crate::video::{concat, encode_episode, probe, VideoSettings};
use crate::{Error, Result};

/// LeRobot v3.0's video path template.
pub const VIDEO_PATH_V3: &str =
    "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";

/// Where the per-episode encodes wait for their file, under the dataset being written.
const PARTS_DIR: &str = ".video-parts";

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
    parts: Vec<PathBuf>,
    bytes: u64,
    /// Episodes in this file so far: their frames (the file's length in frames).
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
                    parts: Vec::new(),
                    bytes: 0,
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

    /// Encodes every camera of `episodes` (dataset indices from `first_index`), in parallel; gives
    /// each episode's part files in camera order.
    pub fn encode(&self, episodes: &[&Episode], first_index: usize) -> Result<Vec<Vec<PathBuf>>> {
        let parts = self.root.join(PARTS_DIR);
        std::fs::create_dir_all(&parts).map_err(|e| Error::io(&parts, e))?;
        let jobs: Vec<(usize, usize)> = (0..episodes.len())
            .flat_map(|e| (0..self.cameras.len()).map(move |c| (e, c)))
            .collect();
        let encoded = jobs
            .par_iter()
            .map(|&(e, c)| {
                let camera = &self.cameras[c];
                let out = parts.join(format!("{c:03}-{:09}.mp4", first_index + e));
                let Some(Column::Image(frames)) = episodes[e].columns.get(camera.feature) else {
                    return Err(Error::invalid(
                        format!("episode {}", first_index + e),
                        format!("feature `{}` is not an image column", camera.name),
                    ));
                };
                encode_episode(frames, camera.size, self.fps, &self.settings, &out)?;
                Ok(out)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(encoded
            .chunks(self.cameras.len().max(1))
            .map(<[PathBuf]>::to_vec)
            .collect())
    }

    /// Appends one episode of `length` frames (its `parts`, from [`VideoFiles::encode`]); gives its
    /// place in each camera's file.
    pub fn append(&mut self, parts: Vec<PathBuf>, length: usize) -> Result<Vec<VideoPlace>> {
        let limit = self.settings.file_size_mb * 1024 * 1024;
        let fps = f64::from(self.fps);
        let mut places = Vec::with_capacity(parts.len());
        for (c, part) in parts.into_iter().enumerate() {
            let bytes = std::fs::metadata(&part)
                .map_err(|e| Error::io(&part, e))?
                .len();
            let camera = &mut self.cameras[c];
            places.push(VideoPlace {
                chunk_index: camera.location.0,
                file_index: camera.location.1,
                from_timestamp: camera.frames as f64 / fps,
                to_timestamp: (camera.frames + length) as f64 / fps,
            });
            camera.parts.push(part);
            camera.bytes += bytes;
            camera.frames += length;
            if camera.bytes >= limit {
                close(&self.root, camera)?;
            }
        }
        Ok(places)
    }

    /// Writes every camera's last file; gives each camera's `info` block for `info.json`, read back
    /// from its first file's stream.
    pub fn finish(mut self) -> Result<Vec<(String, Value)>> {
        let mut infos = Vec::new();
        for camera in &mut self.cameras {
            close(&self.root, camera)?;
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
        let parts = self.root.join(PARTS_DIR);
        if parts.exists() {
            std::fs::remove_dir_all(&parts).map_err(|e| Error::io(&parts, e))?;
        }
        Ok(infos)
    }
}

/// Joins `camera`'s parts into its current file and moves it to the next file.
fn close(root: &Path, camera: &mut OpenVideo) -> Result<()> {
    if camera.parts.is_empty() {
        return Ok(());
    }
    let (chunk_index, file_index) = camera.location;
    let path = root.join(
        expand_template(
            VIDEO_PATH_V3,
            &[("chunk_index", chunk_index), ("file_index", file_index)],
        )
        .replace("{video_key}", &camera.name),
    );
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    match camera.parts.as_slice() {
        [one] => std::fs::rename(one, &path).map_err(|e| Error::io(&path, e))?,
        parts => {
            concat(parts, &path)?;
            for part in parts {
                std::fs::remove_file(part).map_err(|e| Error::io(part, e))?;
            }
        }
    }
    camera.first.get_or_insert(path);
    camera.parts.clear();
    camera.bytes = 0;
    camera.frames = 0;
    camera.location = next_file_location(camera.location);
    Ok(())
}
