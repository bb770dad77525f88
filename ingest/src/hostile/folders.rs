//! Folder inputs for the fuzz targets: a small template LeRobot v3.0 dataset and a small zarr
//! ReplayBuffer, built here, one of whose files an input replaces: `[file selector byte][the file's
//! bytes]` (the selector taken modulo the number of files, in path order).

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use dpdata_media::video::{Decoder, FrameStream};
use dpdata_schemas::lerobot::LeRobotWriter;
use dpdata_schemas::{Column, DatasetSpec, Episode, EpisodeOrigin, FeatureSpec};
use zarrs::array::{data_type, ArrayBuilder, ArraySubset};
use zarrs::storage::store::MemoryStore;
use zarrs::storage::{ListableStorageTraits, ReadableStorageTraits};

use super::Outcome;
use crate::source::lerobot::LeRobotSource;
use crate::source::zarr::ZarrSource;
use crate::source::{ArraySource, EpisodeRead, RawEpisode};

/// A folder as its files: paths relative to the root (sorted) and their bytes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Template {
    files: Vec<(String, Vec<u8>)>,
}

impl Template {
    /// The seeds: every file's own bytes behind its selector.
    pub fn seeds(&self) -> Vec<Vec<u8>> {
        (0..self.files.len())
            .map(|i| self.seed_for(i, &self.files[i].1))
            .collect()
    }

    /// The bytes of the template's file at `path`, if it has one.
    pub fn file(&self, path: &str) -> Option<&[u8]> {
        self.files
            .iter()
            .find(|(p, _)| p == path)
            .map(|(_, bytes)| bytes.as_slice())
    }

    /// The input that replaces the file at `path` with `bytes`, if the template has that file.
    pub fn seed_at(&self, path: &str, bytes: &[u8]) -> Option<Vec<u8>> {
        let index = self.files.iter().position(|(p, _)| p == path)?;
        Some(self.seed_for(index, bytes))
    }

    fn seed_for(&self, index: usize, bytes: &[u8]) -> Vec<u8> {
        let mut seed = vec![index as u8];
        seed.extend_from_slice(bytes);
        seed
    }

    /// Writes the template, with the file `data` selects replaced by the rest of `data`, into a
    /// scratch folder of this thread, runs `read` on it, and removes it.
    fn with_input<T>(
        &self,
        data: &[u8],
        read: impl FnOnce(&Path) -> Result<T, String>,
    ) -> Result<T, String> {
        let Some((&selector, bytes)) = data.split_first() else {
            return Err("empty input".into());
        };
        let replaced = usize::from(selector) % self.files.len().max(1);
        self.written(Some((replaced, bytes)), read)
    }

    /// Writes the template (the file of index `replaced.0` replaced by `replaced.1`) into a scratch
    /// folder of this thread, runs `read` on it, and removes it.
    fn written<T>(
        &self,
        replaced: Option<(usize, &[u8])>,
        read: impl FnOnce(&Path) -> Result<T, String>,
    ) -> Result<T, String> {
        let root = scratch_folder("input");
        let _ = std::fs::remove_dir_all(&root);
        for (i, (path, original)) in self.files.iter().enumerate() {
            let file = root.join(path);
            if let Some(parent) = file.parent() {
                std::fs::create_dir_all(parent).map_err(|e| e.to_string())?;
            }
            let contents = match replaced {
                Some((at, bytes)) if at == i => bytes,
                _ => original,
            };
            std::fs::write(&file, contents).map_err(|e| e.to_string())?;
        }
        let result = read(&root);
        let _ = std::fs::remove_dir_all(&root);
        result
    }

    /// Every file under `root`.
    fn read(root: &Path) -> std::io::Result<Template> {
        let mut files = Vec::new();
        let mut pending = vec![root.to_path_buf()];
        while let Some(dir) = pending.pop() {
            for entry in std::fs::read_dir(&dir)? {
                let path = entry?.path();
                if path.is_dir() {
                    pending.push(path);
                } else {
                    let relative = path.strip_prefix(root).unwrap_or(&path);
                    files.push((relative.display().to_string(), std::fs::read(&path)?));
                }
            }
        }
        files.sort();
        Ok(Template { files })
    }
}

/// A folder of this process and thread under the temporary folder.
fn scratch_folder(what: &str) -> PathBuf {
    let thread = format!("{:?}", std::thread::current().id());
    let thread: String = thread.chars().filter(char::is_ascii_digit).collect();
    std::env::temp_dir().join(format!(
        "dpdata-hostile-{what}-{}-{thread}",
        std::process::id()
    ))
}

/// The width and height of the frames [`av1_video`] decodes (the smoke run's seed is 64x64).
pub const AV1_SIDE: u32 = 64;

/// An MP4 file through the in-process AV1 decoder (MP4 sample table, libdav1d, RGB conversion) as
/// [`AV1_SIDE`]-square frames: every frame, or the first error (a file the process does not cover,
/// a damaged frame).
pub fn av1_video(data: &[u8]) -> Result<Outcome, String> {
    let root = scratch_folder("video");
    std::fs::create_dir_all(&root).map_err(|e| e.to_string())?;
    let file = root.join("input.mp4");
    let decoded = std::fs::write(&file, data)
        .map_err(|e| e.to_string())
        .and_then(|()| {
            let mut stream = FrameStream::open_with(Decoder::Dav1d, &file, 0.0, AV1_SIDE, AV1_SIDE)
                .map_err(|e| e.to_string())?;
            let mut outcome = Outcome::default();
            while stream.next_frame().map_err(|e| e.to_string())?.is_some() {
                outcome.read += 1;
                outcome.decoded += 1;
            }
            Ok(outcome)
        });
    let _ = std::fs::remove_dir_all(&root);
    decoded
}

/// The LeRobot template: two episodes of five frames (two tasks), a 3-number state, a 2-number action
/// and a 4x4 RGB image, as dpdata's writer lays out LeRobot v3.0.
pub fn lerobot_template() -> &'static Template {
    static TEMPLATE: OnceLock<Template> = OnceLock::new();
    TEMPLATE.get_or_init(|| build_lerobot().unwrap_or_default())
}

fn build_lerobot() -> Result<Template, String> {
    let spec = DatasetSpec {
        fps: 10,
        robot_type: Some("fuzz".into()),
        features: vec![
            FeatureSpec::vector("observation.state", 3, None),
            FeatureSpec::vector("action", 2, None),
            FeatureSpec::image("observation.image", 4, 4, 3),
        ],
    };
    let episodes = (0..2)
        .map(|e| {
            let length = 5;
            let frame = |k: usize, d: usize| (e * 100 + k * 10 + d) as f32 * 0.01;
            let png = |k: usize| {
                let pixels: Vec<u8> = (0..48).map(|i| (i * 5 + k * 17 + e * 31) as u8).collect();
                dpdata_media::images::encode_png(&pixels, 4, 4, 3)
            };
            Ok(Episode {
                task: format!("task {e}"),
                length,
                columns: vec![
                    Column::Vector((0..length * 3).map(|i| frame(i / 3, i % 3)).collect()),
                    Column::Vector((0..length * 2).map(|i| frame(i / 2, i % 2)).collect()),
                    Column::Image((0..length).map(png).collect::<Result<_, _>>()?),
                ],
                origin: EpisodeOrigin {
                    input: 0,
                    source_episode: e,
                    from_frame: 0,
                    to_frame: length,
                },
            })
        })
        .collect::<dpdata_schemas::Result<Vec<_>>>()
        .map_err(|e| e.to_string())?;
    let root = scratch_folder("lerobot-template");
    let _ = std::fs::remove_dir_all(&root);
    let written = (|| {
        let mut writer = LeRobotWriter::create(&root, spec)?;
        writer.write_episodes(episodes)?;
        writer.finish().map(|_| ())
    })();
    let template = written
        .map_err(|e| e.to_string())
        .and_then(|()| Template::read(&root).map_err(|e| e.to_string()));
    let _ = std::fs::remove_dir_all(&root);
    template
}

/// A LeRobot dataset (the template with one file replaced): opened, and every episode read through
/// the source ingest uses.
pub fn lerobot(data: &[u8]) -> Result<Outcome, String> {
    lerobot_template().with_input(data, |root| {
        let source = LeRobotSource::open(root, &dpdata_schemas::Config::default())
            .map_err(|e| e.to_string())?;
        read_all(&source)
    })
}

/// A LeRobot dataset (the template with one file replaced) through `dpdata check`: its episodes and
/// frames when it finds no error, else the first error's message.
pub fn lerobot_check(data: &[u8]) -> Result<Outcome, String> {
    lerobot_template().with_input(data, |root| {
        let report = crate::check::check(root, false);
        match report
            .findings
            .iter()
            .find(|f| f.severity == crate::check::Severity::Error)
        {
            Some(error) => Err(error.message.clone()),
            None => Ok(Outcome {
                read: report.episodes as u64,
                decoded: report.frames as u64,
            }),
        }
    })
}

/// A `dpdata.toml` (the bytes as UTF-8 TOML) parsed, validated and planned against the LeRobot
/// template as `dpdata config check FILE --input` plans it (the mapping against the template's
/// arrays, the window against its episodes): its episodes and chunk rows, or its refusal.
pub fn config(data: &[u8]) -> Result<Outcome, String> {
    let text = std::str::from_utf8(data).map_err(|e| e.to_string())?;
    let config = dpdata_schemas::Config::parse(text).map_err(|e| e.to_string())?;
    lerobot_template().written(None, |root| {
        let planned = crate::check_input(root, Some(crate::SourceKind::Lerobot), &config)
            .map_err(|e| e.to_string())?;
        let windows = planned.episodes.ok_or("a dataset input without episodes")?;
        Ok(Outcome {
            read: windows.count as u64,
            decoded: windows.chunk_rows as u64,
        })
    })
}

/// Every episode of `source`, with all its arrays: episodes read and frames built.
fn read_all(source: &dyn ArraySource) -> Result<Outcome, String> {
    let needed: Vec<String> = source.arrays().into_iter().map(|a| a.name).collect();
    let build = |raw: RawEpisode| -> crate::Result<Episode> {
        Ok(Episode {
            task: raw.task.unwrap_or_default(),
            length: raw.length,
            columns: Vec::new(),
            origin: raw.origin,
        })
    };
    let mut outcome = Outcome::default();
    source
        .episodes(
            &EpisodeRead {
                index: 0,
                needed: &needed,
                range: None,
                keep_going: false,
            },
            &build,
            &mut |episodes| {
                outcome.read += episodes.len() as u64;
                outcome.decoded += episodes.iter().map(|e| e.length as u64).sum::<u64>();
                Ok(())
            },
        )
        .map_err(|e| e.to_string())?;
    Ok(outcome)
}

/// The zarr template: a diffusion_policy ReplayBuffer of two episodes (3 and 7 rows) with
/// `meta/episode_ends` (zarr v2, uncompressed), `data/state` (v2, zstd), `data/action` (v3, blosc
/// zstd with shuffle) and `data/img` (v3, 4x4x3 uint8, zstd).
pub fn zarr_template() -> &'static Template {
    static TEMPLATE: OnceLock<Template> = OnceLock::new();
    TEMPLATE.get_or_init(|| build_zarr().unwrap_or_default())
}

fn v2_array(shape: &[u64], chunks: &[u64], dtype: &str, compressor: &str) -> Vec<u8> {
    format!(
        r#"{{"chunks": {chunks:?}, "compressor": {compressor}, "dtype": "{dtype}", "fill_value": 0, "filters": null, "order": "C", "shape": {shape:?}, "zarr_format": 2}}"#
    )
    .into_bytes()
}

fn build_zarr() -> Result<Template, String> {
    let fail = |e: &dyn std::fmt::Display| e.to_string();
    let group = br#"{"zarr_format": 2}"#.to_vec();
    let ends: Vec<u8> = [3i64, 10].iter().flat_map(|e| e.to_le_bytes()).collect();
    let state: Vec<u8> = (0..20)
        .flat_map(|i| (i as f32 * 0.5).to_le_bytes())
        .collect();
    let zstd_state = |rows: std::ops::Range<usize>| {
        zstd::encode_all(&state[rows.start * 8..rows.end * 8], 3).map_err(|e| fail(&e))
    };
    let mut files = vec![
        (".zgroup".to_string(), group.clone()),
        ("data/.zgroup".to_string(), group.clone()),
        ("meta/.zgroup".to_string(), group),
        (
            "meta/episode_ends/.zarray".to_string(),
            v2_array(&[2], &[2], "<i8", "null"),
        ),
        ("meta/episode_ends/0".to_string(), ends),
        (
            "data/state/.zarray".to_string(),
            v2_array(&[10, 2], &[6, 2], "<f4", r#"{"id": "zstd", "level": 3}"#),
        ),
        ("data/state/0.0".to_string(), zstd_state(0..6)?),
        ("data/state/1.0".to_string(), zstd_state(6..10)?),
    ];
    let store = Arc::new(MemoryStore::new());
    let blosc = zarrs::array::codec::BloscCodec::new(
        zarrs::array::codec::bytes_to_bytes::blosc::BloscCompressor::Zstd,
        5.try_into().map_err(|e| fail(&e))?,
        None,
        zarrs::array::codec::bytes_to_bytes::blosc::BloscShuffleMode::Shuffle,
        Some(4),
    )
    .map_err(|e| fail(&e))?;
    let action = ArrayBuilder::new(vec![10, 2], vec![4, 2], data_type::float32(), 0.0f32)
        .bytes_to_bytes_codecs(vec![Arc::new(blosc)])
        .build(store.clone(), "/data/action")
        .map_err(|e| fail(&e))?;
    action.store_metadata().map_err(|e| fail(&e))?;
    let values: Vec<f32> = (0..20).map(|i| i as f32 * -0.25).collect();
    action
        .store_array_subset(&ArraySubset::new_with_shape(vec![10, 2]), values)
        .map_err(|e| fail(&e))?;
    let img = ArrayBuilder::new(vec![10, 4, 4, 3], vec![5, 4, 4, 3], data_type::uint8(), 0u8)
        .bytes_to_bytes_codecs(vec![Arc::new(zarrs::array::codec::ZstdCodec::new(
            3, false,
        ))])
        .build(store.clone(), "/data/img")
        .map_err(|e| fail(&e))?;
    img.store_metadata().map_err(|e| fail(&e))?;
    let pixels: Vec<u8> = (0..480).map(|i| (i * 7) as u8).collect();
    img.store_array_subset(&ArraySubset::new_with_shape(vec![10, 4, 4, 3]), pixels)
        .map_err(|e| fail(&e))?;
    for key in store.list().map_err(|e| fail(&e))? {
        if let Some(bytes) = store.get(&key).map_err(|e| fail(&e))? {
            files.push((key.as_str().to_string(), bytes.to_vec()));
        }
    }
    files.sort();
    Ok(Template { files })
}

/// A zarr ReplayBuffer (the template with one file replaced): opened, and every episode read with
/// every array, through the source ingest uses.
pub fn zarr(data: &[u8]) -> Result<Outcome, String> {
    zarr_template().with_input(data, |root| {
        let source = ZarrSource::open(root).map_err(|e| e.to_string())?;
        read_all(&source)
    })
}
