//! diffusion_policy ReplayBuffer zarr folders: `data/<key>` arrays sharing axis 0, `meta/episode_ends`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use dpdata_schemas::config::Config;
use dpdata_schemas::{Episode, EpisodeOrigin};
use rayon::prelude::*;
use serde_json::Value;
use zarrs::array::{Array, ArraySubset};
use zarrs::filesystem::FilesystemStore;

use super::{ArraySource, BuildEpisode, EpisodeRead, RawEpisode, EPISODE_BATCH};
use crate::mapping::{SourceArray, SourceColumn};
use crate::{Error, Result};

/// One array of the buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZarrArrayInfo {
    /// Key under `data/`.
    pub name: String,
    /// Full shape.
    pub shape: Vec<u64>,
    /// numpy dtype string (`<f4`, `<i8`, `|u1`, ...).
    pub dtype: String,
}

/// An opened ReplayBuffer.
pub struct ZarrSource {
    path: PathBuf,
    handles: Vec<Array<FilesystemStore>>,
    /// The data arrays, by name.
    pub arrays: Vec<ZarrArrayInfo>,
    /// Exclusive episode ends.
    pub episode_ends: Vec<u64>,
}

/// What an array's metadata file declares.
struct ArrayMetadata {
    shape: Vec<u64>,
    /// The regular chunk grid's chunk shape (`None`: another grid).
    chunks: Option<Vec<u64>>,
    dtype: String,
}

fn array_metadata(dir: &Path) -> Option<ArrayMetadata> {
    let (file, v3) = if dir.join(".zarray").is_file() {
        (dir.join(".zarray"), false)
    } else if dir.join("zarr.json").is_file() {
        (dir.join("zarr.json"), true)
    } else {
        return None;
    };
    let value: Value = serde_json::from_slice(&std::fs::read(file).ok()?).ok()?;
    if value
        .get("node_type")
        .and_then(Value::as_str)
        .is_some_and(|t| t != "array")
    {
        return None;
    }
    let numbers = |v: Option<&Value>| -> Option<Vec<u64>> {
        v?.as_array()?.iter().map(Value::as_u64).collect()
    };
    let shape = numbers(value.get("shape"))?;
    let chunks = if v3 {
        numbers(value.pointer("/chunk_grid/configuration/chunk_shape"))
            .filter(|_| value.pointer("/chunk_grid/name") == Some(&Value::from("regular")))
    } else {
        numbers(value.get("chunks"))
    };
    let dtype = match value.get(if v3 { "data_type" } else { "dtype" })? {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    };
    Some(ArrayMetadata {
        shape,
        chunks,
        dtype,
    })
}

/// A numpy dtype without its byte-order mark (`<f4` -> `f4`).
fn base_dtype(dtype: &str) -> &str {
    dtype.trim_start_matches(['<', '>', '|', '='])
}

/// Bytes per element of the dtypes dpdata reads (8, the widest of them, for any other).
fn element_size(dtype: &str) -> u64 {
    match base_dtype(dtype) {
        "u1" | "uint8" | "b1" | "bool" => 1,
        "f4" | "float32" | "i4" | "int32" => 4,
        _ => 8,
    }
}

/// The most bytes an array may decode to (whole, or one chunk): 1024 times the bytes of its files
/// (Push-T's images decode to 24 times theirs), and at least 64 MiB, so that a few bytes of metadata
/// cannot declare terabytes of missing chunks.
fn decoded_limit(dir: &Path) -> u64 {
    const FLOOR: u64 = 64 << 20;
    let mut bytes = 0u64;
    let mut pending = vec![dir.to_path_buf()];
    while let Some(folder) = pending.pop() {
        for entry in std::fs::read_dir(&folder).into_iter().flatten().flatten() {
            match entry.metadata() {
                Ok(m) if m.is_dir() => pending.push(entry.path()),
                Ok(m) => bytes = bytes.saturating_add(m.len()),
                Err(_) => {}
            }
        }
    }
    bytes.saturating_mul(1024).max(FLOOR)
}

/// Checks that the array at `dir` (whole, and each chunk) decodes to no more than its files justify.
fn check_decoded_size(dir: &Path, metadata: &ArrayMetadata) -> Result<()> {
    let size = element_size(&metadata.dtype);
    let bytes = |shape: &[u64]| {
        shape
            .iter()
            .try_fold(size, |acc, &d| acc.checked_mul(d))
            .unwrap_or(u64::MAX)
    };
    let Some(chunks) = &metadata.chunks else {
        return Err(Error::input(
            dir,
            "only regular chunk grids are read (the metadata names no regular chunk shape)",
        ));
    };
    let limit = decoded_limit(dir);
    for (what, shape) in [("the array", &metadata.shape), ("one chunk", chunks)] {
        let decoded = bytes(shape);
        if decoded > limit {
            return Err(Error::input(
                dir,
                format!(
                    "{what} of shape {shape:?} and dtype {} decodes to {decoded} bytes, more than its files can hold (limit {limit}: 1024 times their size, at least 64 MiB)",
                    metadata.dtype
                ),
            ));
        }
    }
    Ok(())
}

impl ZarrSource {
    /// Opens the buffer at `path` and checks that every array covers `episode_ends[-1]` rows.
    pub fn open(path: &Path) -> Result<ZarrSource> {
        dpdata_schemas::confine::check_tree(path, "zarr store")?;
        let store = Arc::new(
            FilesystemStore::new(path)
                .map_err(|e| Error::input(path, format!("cannot open as zarr: {e}")))?,
        );
        let ends_dir = path.join("meta/episode_ends");
        let Some(ends_metadata) = array_metadata(&ends_dir) else {
            return Err(Error::input(
                path,
                "no meta/episode_ends array: not a diffusion_policy ReplayBuffer",
            ));
        };
        check_decoded_size(&ends_dir, &ends_metadata)?;
        let ends_array = Array::open(store.clone(), "/meta/episode_ends")
            .map_err(|e| Error::input(&ends_dir, format!("cannot open: {e}")))?;
        let n = ends_array.shape().first().copied().unwrap_or(0);
        let ends: Vec<i64> = ends_array
            .retrieve_array_subset::<Vec<i64>>(&ArraySubset::new_with_shape(vec![n]))
            .map_err(|e| Error::input(&ends_dir, format!("cannot read: {e}")))?;
        if ends.windows(2).any(|w| w[1] < w[0]) || ends.first().is_some_and(|e| *e < 0) {
            return Err(Error::input(
                &ends_dir,
                "episode ends are not non-decreasing and non-negative",
            ));
        }
        let episode_ends: Vec<u64> = ends.iter().map(|e| *e as u64).collect();
        let data = path.join("data");
        let mut arrays = Vec::new();
        let entries = std::fs::read_dir(&data)
            .map_err(|e| Error::input(&data, format!("cannot list the data arrays: {e}")))?;
        for entry in entries {
            let entry = entry.map_err(|e| Error::input(&data, e.to_string()))?;
            if let Some(metadata) = array_metadata(&entry.path()) {
                check_decoded_size(&entry.path(), &metadata)?;
                arrays.push(ZarrArrayInfo {
                    name: entry.file_name().to_string_lossy().into_owned(),
                    shape: metadata.shape,
                    dtype: metadata.dtype,
                });
            }
        }
        arrays.sort_by(|a, b| a.name.cmp(&b.name));
        let handles = arrays
            .iter()
            .map(|a| {
                Array::open(store.clone(), &format!("/data/{}", a.name))
                    .map_err(|e| Error::input(data.join(&a.name), format!("cannot open: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let total = episode_ends.last().copied().unwrap_or(0);
        let disagree: Vec<String> = arrays
            .iter()
            .filter(|a| a.shape.first().copied() != Some(total))
            .map(|a| {
                format!(
                    "data/{} has {} rows",
                    a.name,
                    a.shape.first().copied().unwrap_or(0)
                )
            })
            .collect();
        if !disagree.is_empty() {
            return Err(Error::input(
                path,
                format!(
                    "arrays disagree in length: meta/episode_ends ends at {total}, but {}",
                    disagree.join(", ")
                ),
            ));
        }
        Ok(ZarrSource {
            path: path.to_path_buf(),
            handles,
            arrays,
            episode_ends,
        })
    }

    /// Opens the buffer for an ingest with `config`, which must map its arrays to features.
    pub fn open_mapped(path: &Path, config: &Config) -> Result<ZarrSource> {
        let source = ZarrSource::open(path)?;
        if config.features.is_empty() {
            let names: Vec<&str> = source.arrays.iter().map(|a| a.name.as_str()).collect();
            return Err(Error::input(
                path,
                format!("a zarr input needs [features] in the config mapping its arrays {names:?} (see presets/pusht.toml)"),
            ));
        }
        Ok(source)
    }

    /// Row ranges of every episode.
    pub fn episode_ranges(&self) -> Vec<(u64, u64)> {
        let mut start = 0;
        self.episode_ends
            .iter()
            .map(|end| {
                let range = (start, *end);
                start = *end;
                range
            })
            .collect()
    }

    /// Rows `start..end` of `data/<name>`, flattened: 8-bit values as they are, the others as f32.
    pub fn read_rows(&self, name: &str, start: u64, end: u64) -> Result<SourceColumn> {
        let position = self
            .arrays
            .iter()
            .position(|a| a.name == name)
            .ok_or_else(|| Error::input(&self.path, format!("no array data/{name}")))?;
        let (info, array) = (&self.arrays[position], &self.handles[position]);
        let array_path = self.path.join("data").join(name);
        let mut ranges = Vec::with_capacity(info.shape.len());
        ranges.push(start..end);
        ranges.extend(info.shape[1..].iter().map(|d| 0..*d));
        let subset = ArraySubset::new_with_ranges(&ranges);
        let fail = |e: zarrs::array::ArrayError| {
            Error::input(&array_path, format!("cannot read rows {start}..{end}: {e}"))
        };
        let dtype = base_dtype(&info.dtype);
        let values = match dtype {
            "f4" | "float32" => retrieve_f32::<f32>(array, &subset, |v| v),
            "f8" | "float64" => retrieve_f32::<f64>(array, &subset, |v| v as f32),
            "i8" | "int64" => retrieve_f32::<i64>(array, &subset, |v| v as f32),
            "i4" | "int32" => retrieve_f32::<i32>(array, &subset, |v| v as f32),
            "u1" | "uint8" => {
                let pixels = array.retrieve_array_subset::<Vec<u8>>(&subset);
                return Ok(SourceColumn::Pixels(pixels.map_err(fail)?));
            }
            "b1" | "bool" => retrieve_f32::<bool>(array, &subset, |v| f32::from(u8::from(v))),
            other => {
                return Err(Error::input(
                    &array_path,
                    format!("dtype `{other}` is not supported (float, int, uint8, bool are)"),
                ))
            }
        };
        Ok(SourceColumn::Values(values.map_err(fail)?))
    }
}

/// The most bytes of decoded rows one batch of episodes reads at once (at least one episode is
/// read, however long): it bounds ingest's memory for camera arrays (Push-T's 96x96 frames: about
/// 7 episodes of 161 frames a batch).
pub const BATCH_BYTES: u64 = 32 << 20;

/// Bytes per element once read: 1 for 8-bit arrays (kept as they are), 4 for the others (f32).
fn decoded_size(dtype: &str) -> u64 {
    match base_dtype(dtype) {
        "u1" | "uint8" => 1,
        _ => 4,
    }
}

/// Consecutive episodes in batches of at most [`EPISODE_BATCH`] episodes and [`BATCH_BYTES`] of
/// decoded rows (`frame_bytes` a frame), each batch at least one episode.
fn byte_capped_batches(
    ranges: &[(usize, (u64, u64))],
    frame_bytes: u64,
) -> impl Iterator<Item = &[(usize, (u64, u64))]> {
    let mut rest = ranges;
    std::iter::from_fn(move || {
        if rest.is_empty() {
            return None;
        }
        let mut bytes = 0u64;
        let take = rest
            .iter()
            .take(EPISODE_BATCH)
            .take_while(|(_, (start, end))| {
                bytes = bytes.saturating_add((end - start).saturating_mul(frame_bytes));
                bytes <= BATCH_BYTES
            })
            .count()
            .max(1);
        let (batch, next) = rest.split_at(take);
        rest = next;
        Some(batch)
    })
}

/// Reads `subset` as elements of `T` and converts each to f32.
fn retrieve_f32<T>(
    array: &Array<FilesystemStore>,
    subset: &ArraySubset,
    convert: impl Fn(T) -> f32,
) -> std::result::Result<Vec<f32>, zarrs::array::ArrayError>
where
    Vec<T>: zarrs::array::FromArrayBytes,
{
    Ok(array
        .retrieve_array_subset::<Vec<T>>(subset)?
        .into_iter()
        .map(convert)
        .collect())
}

impl ArraySource for ZarrSource {
    /// The arrays, with their row shapes after axis 0.
    fn arrays(&self) -> Vec<SourceArray> {
        self.arrays
            .iter()
            .map(|a| SourceArray {
                name: a.name.clone(),
                row_shape: a.shape[1..].iter().map(|d| *d as usize).collect(),
            })
            .collect()
    }

    fn fps(&self) -> Option<u32> {
        None
    }

    fn robot_type(&self) -> Option<String> {
        None
    }

    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }

    /// Batches of episodes: one read per needed array for the whole batch (so a chunk shared by two
    /// episodes is decoded once), the episodes built in parallel, and the next batch read and built
    /// while `sink` writes the current one.
    fn episode_count(&self) -> usize {
        self.episode_ends.len()
    }

    fn select(&mut self, _selection: &super::EpisodeSelection) -> Result<()> {
        Err(Error::input(
            &self.path,
            "a zarr input cannot select episodes (only a LeRobot dataset can be repaired)",
        ))
    }

    fn episode_lengths(&self) -> Vec<usize> {
        self.episode_ranges()
            .iter()
            .map(|(start, end)| end.saturating_sub(*start) as usize)
            .collect()
    }

    fn episodes(
        &self,
        read: &EpisodeRead<'_>,
        build: &BuildEpisode<'_>,
        sink: &mut dyn FnMut(Vec<Episode>) -> Result<()>,
    ) -> Result<Vec<String>> {
        let all = self.episode_ranges();
        let empty = all.iter().filter(|(s, e)| e <= s).count();
        let taken = read.range.clone().unwrap_or(0..all.len());
        let ranges: Vec<(usize, (u64, u64))> = all
            .into_iter()
            .enumerate()
            .filter(|(episode, (s, e))| e > s && taken.contains(episode))
            .collect();
        let frame_bytes: u64 = read
            .needed
            .iter()
            .filter_map(|name| self.arrays.iter().find(|a| a.name == *name))
            .map(|a| a.shape[1..].iter().product::<u64>() * decoded_size(&a.dtype))
            .sum();
        let build_batch = |batch: &[(usize, (u64, u64))]| -> Result<Vec<Episode>> {
            let (first, last) = (batch[0].1 .0, batch[batch.len() - 1].1 .1);
            let block = read
                .needed
                .iter()
                .map(|name| self.read_rows(name, first, last).map(|c| (name, c)))
                .collect::<Result<Vec<_>>>()?;
            batch
                .par_iter()
                .map(|&(episode, (start, end))| {
                    let rows = (start - first) as usize..(end - first) as usize;
                    let columns = block
                        .iter()
                        .map(|(name, column)| {
                            let rows = column.rows(rows.clone(), (last - first) as usize);
                            ((*name).clone(), rows)
                        })
                        .collect();
                    build(RawEpisode {
                        columns,
                        length: (end - start) as usize,
                        task: None,
                        origin: EpisodeOrigin {
                            input: read.index,
                            source_episode: episode,
                            from_frame: start as usize,
                            to_frame: end as usize,
                        },
                    })
                })
                .collect()
        };
        // With keep_going, a batch that fails is built again episode by episode, and the episodes
        // that still fail are left out and named.
        let one_by_one = |batch: &[(usize, (u64, u64))]| {
            let mut episodes = Vec::new();
            let mut skipped = Vec::new();
            for episode in batch {
                match build_batch(std::slice::from_ref(episode)) {
                    Ok(built) => episodes.extend(built),
                    Err(e) => {
                        skipped.push(format!("episode {} skipped (--keep-going): {e}", episode.0))
                    }
                }
            }
            (episodes, skipped)
        };
        let mut left_out = Vec::new();
        if empty > 0 {
            left_out.push(format!("{empty} empty episodes skipped"));
        }
        type Built = Result<(Vec<Episode>, Vec<String>)>;
        std::thread::scope(|scope| -> Result<()> {
            let (sender, batches) = std::sync::mpsc::sync_channel::<Built>(1);
            scope.spawn(move || {
                for batch in byte_capped_batches(&ranges, frame_bytes) {
                    let built = match build_batch(batch) {
                        Err(_) if read.keep_going => Ok(one_by_one(batch)),
                        built => built.map(|episodes| (episodes, Vec::new())),
                    };
                    let failed = built.is_err();
                    if sender.send(built).is_err() || failed {
                        break;
                    }
                }
            });
            for built in batches {
                let (episodes, skipped) = built?;
                left_out.extend(skipped);
                sink(episodes)?;
            }
            Ok(())
        })?;
        Ok(left_out)
    }
}
