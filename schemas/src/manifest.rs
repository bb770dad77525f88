//! `dpdata/manifest.json`: what built the dataset (version, config and its hash, inputs with their
//! hashes) and where every episode came from.

use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::{hex, Config};
use crate::episode::EpisodeOrigin;
use crate::{Error, Result};

/// The format tag of `manifest.json`.
pub const MANIFEST_FORMAT: &str = "dpdata.manifest/1";

/// One input of an ingest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputRecord {
    /// The path as given.
    pub path: String,
    /// The detected or forced kind (`lerobot`, `zarr`, ...).
    pub kind: String,
    /// Total bytes (all files for a folder).
    pub size: u64,
    /// sha256 of the file, or of every file's relative path and content for a folder.
    pub sha256: String,
    /// In a shard's manifest: the input's place in the whole ingest's list of inputs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<usize>,
}

/// Which part of a sharded ingest a dataset is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardRecord {
    /// This shard, `0..count`.
    pub index: usize,
    /// How many shards the ingest was split into.
    pub count: usize,
}

/// How an episode came to be.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lineage {
    /// `original`, `mirror`, `erase` or `synthetic`.
    pub kind: String,
    /// The episode it was derived from (its index in the same dataset).
    pub parent: Option<usize>,
    /// Transform parameters.
    pub params: Option<serde_json::Value>,
    /// The seed of the transform's random draws, when it has any.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Whether a simulator replayed it and it reached its expected outcome: `true` (originals are
    /// taken as valid), `false`, or `null` when no simulator checked it.
    pub validated: Option<bool>,
}

impl Lineage {
    /// An episode read from an input as it is.
    pub fn original() -> Lineage {
        Lineage {
            kind: "original".into(),
            parent: None,
            params: None,
            seed: None,
            validated: Some(true),
        }
    }
}

/// One episode's provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeProvenance {
    /// Index in the dataset.
    pub episode_index: usize,
    /// Where its frames came from.
    pub origin: EpisodeOrigin,
    /// How it was made.
    pub lineage: Lineage,
}

/// The content of `dpdata/manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`MANIFEST_FORMAT`].
    pub format: String,
    /// The dpdata version that wrote it.
    pub dpdata_version: String,
    /// The normalized config.
    pub config: Config,
    /// sha256 of the normalized config.
    pub config_hash: String,
    /// Every input.
    pub inputs: Vec<InputRecord>,
    /// Every episode.
    pub episodes: Vec<EpisodeProvenance>,
    /// Seeds used, by purpose.
    pub seeds: std::collections::BTreeMap<String, u64>,
    /// For an augmented dataset: the augment config, its hash and the source dataset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub augment: Option<serde_json::Value>,
    /// For one shard of a sharded ingest: which.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardRecord>,
}

impl Manifest {
    /// Reads `dpdata/manifest.json`.
    pub fn read(path: &Path) -> Result<Manifest> {
        let text = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let manifest: Manifest = serde_json::from_slice(&text).map_err(|e| Error::json(path, e))?;
        if manifest.format != MANIFEST_FORMAT {
            return Err(Error::format(
                path,
                format!("format `{}` is not `{MANIFEST_FORMAT}`", manifest.format),
            ));
        }
        Ok(manifest)
    }

    /// Reads the manifest of the dpdata dataset at `root` (`dpdata/manifest.json`).
    pub fn of_dataset(root: &Path) -> Result<Manifest> {
        let path = root.join("dpdata/manifest.json");
        if !path.is_file() {
            return Err(Error::format(
                root,
                "not a dpdata dataset (no dpdata/manifest.json): make one with `dpdata ingest`",
            ));
        }
        Manifest::read(&path)
    }

    /// The lineage of episode `index`, if the manifest lists it.
    pub fn lineage(&self, index: usize) -> Option<&Lineage> {
        self.episodes
            .iter()
            .find(|e| e.episode_index == index)
            .map(|e| &e.lineage)
    }
}

/// Size and sha256 of a file, or of a folder's files (sorted relative paths, each path and content hashed).
/// Files are read through one fixed buffer, so memory does not grow with them.
pub fn fingerprint(path: &Path) -> Result<(u64, String)> {
    let mut hasher = Sha256::new();
    let mut buffer = vec![0u8; 1 << 20];
    let mut size = 0u64;
    if path.is_dir() {
        let mut files = Vec::new();
        let mut stack = vec![path.to_path_buf()];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
                let p = entry.map_err(|e| Error::io(&dir, e))?.path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    files.push(p);
                }
            }
        }
        files.sort();
        for file in files {
            let mut opened = std::fs::File::open(&file).map_err(|e| Error::io(&file, e))?;
            let len = opened.metadata().map_err(|e| Error::io(&file, e))?.len();
            let relative = file
                .strip_prefix(path)
                .unwrap_or(&file)
                .to_string_lossy()
                .replace('\\', "/");
            hasher.update(relative.as_bytes());
            hasher.update([0]);
            hasher.update(len.to_le_bytes());
            let read = hash_contents(&mut opened, &mut hasher, &mut buffer)
                .map_err(|e| Error::io(&file, e))?;
            if read != len {
                return Err(Error::io(
                    &file,
                    std::io::Error::other(format!(
                        "it changed while it was hashed ({len} bytes, then {read})"
                    )),
                ));
            }
            size += len;
        }
    } else {
        let mut opened = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        size =
            hash_contents(&mut opened, &mut hasher, &mut buffer).map_err(|e| Error::io(path, e))?;
    }
    Ok((size, hex(&hasher.finalize())))
}

/// Feeds everything `reader` gives to `hasher`, a `buffer` at a time; returns the byte count.
fn hash_contents(
    reader: &mut impl std::io::Read,
    hasher: &mut Sha256,
    buffer: &mut [u8],
) -> std::io::Result<u64> {
    let mut total = 0u64;
    loop {
        match reader.read(buffer) {
            Ok(0) => return Ok(total),
            Ok(n) => {
                hasher.update(&buffer[..n]);
                total += n as u64;
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fingerprints_stream_the_bytes_a_whole_read_would_hash() {
        let dir = tempfile::tempdir().expect("tempdir");
        // Three MiB and a bit: more than one buffer, and a short last read.
        let big: Vec<u8> = (0..(3 << 20) + 17)
            .map(|i: u32| (i * 7 % 251) as u8)
            .collect();
        let file = dir.path().join("log.mcap");
        std::fs::write(&file, &big).expect("write");
        std::fs::create_dir(dir.path().join("sub")).expect("sub");
        std::fs::write(dir.path().join("sub/b.bin"), b"second").expect("write");
        assert_eq!(
            fingerprint(&file).expect("file"),
            (big.len() as u64, hex(&Sha256::digest(&big)))
        );
        // A folder: each sorted relative path, a 0, the length and the bytes.
        let mut whole = Sha256::new();
        for (relative, bytes) in [("log.mcap", &big[..]), ("sub/b.bin", &b"second"[..])] {
            whole.update(relative.as_bytes());
            whole.update([0]);
            whole.update((bytes.len() as u64).to_le_bytes());
            whole.update(bytes);
        }
        assert_eq!(
            fingerprint(dir.path()).expect("folder"),
            (big.len() as u64 + 6, hex(&whole.finalize()))
        );
        let missing = fingerprint(&dir.path().join("gone")).expect_err("missing");
        assert!(missing.to_string().contains("gone"), "{missing}");
    }
}
