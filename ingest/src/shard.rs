//! `dpdata ingest --shard I/N`: which part of an ingest one of N jobs writes. A log (one recording)
//! goes whole to the shard its path hashes to, so adding logs moves none of the others; a dataset
//! input (LeRobot, zarr) is split into N contiguous ranges of its episodes, one per shard. Every shard
//! writes a complete dataset, and `dpdata merge` of all N gives the dataset one ingest would have.

use std::ops::Range;
use std::path::Path;
use std::str::FromStr;

use dpdata_schemas::manifest::ShardRecord;
use sha2::{Digest, Sha256};

use crate::{Error, Result};

/// Shard `index` of `count` (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// How many shards the ingest is split into.
    pub count: usize,
}

impl Shard {
    /// Shard `index` of `count`; the error says what is wrong.
    pub fn new(index: usize, count: usize) -> std::result::Result<Shard, String> {
        if count == 0 || index >= count {
            return Err(format!(
                "shard {index}/{count}: the index must be in 0..{count}, and the count at least 1"
            ));
        }
        Ok(Shard { index, count })
    }

    /// The shard a job array gives: `SLURM_ARRAY_TASK_ID` (less `SLURM_ARRAY_TASK_MIN`) of
    /// `SLURM_ARRAY_TASK_COUNT`, or Kubernetes' `JOB_COMPLETION_INDEX` of `count` (required there).
    pub fn from_env(
        count: Option<usize>,
        var: impl Fn(&str) -> Option<String>,
    ) -> std::result::Result<Shard, String> {
        let number = |name: &str| -> std::result::Result<Option<usize>, String> {
            var(name)
                .map(|v| {
                    v.trim()
                        .parse::<usize>()
                        .map_err(|_| format!("{name}={v:?} is not a whole number"))
                })
                .transpose()
        };
        if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
            let min = number("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let slurm_count = number("SLURM_ARRAY_TASK_COUNT")?;
            let count = count.or(slurm_count).ok_or(
                "SLURM_ARRAY_TASK_COUNT is not set: give the count (--shard env/N)".to_string(),
            )?;
            let index = id.checked_sub(min).ok_or(format!(
                "SLURM_ARRAY_TASK_ID {id} is below SLURM_ARRAY_TASK_MIN {min}"
            ))?;
            return Shard::new(index, count);
        }
        if let Some(index) = number("JOB_COMPLETION_INDEX")? {
            let count = count.ok_or(
                "JOB_COMPLETION_INDEX is set but not the count: give it (--shard env/N, N = the Job's completions)"
                    .to_string(),
            )?;
            return Shard::new(index, count);
        }
        Err("--shard env: neither SLURM_ARRAY_TASK_ID nor JOB_COMPLETION_INDEX is set".into())
    }

    /// Whether this shard ingests the log at `path` (as given on the command line, or as a folder
    /// of logs expands): the first 8 bytes of the path's sha256, modulo the count.
    pub fn takes_log(&self, path: &Path) -> bool {
        let digest = Sha256::digest(path.to_string_lossy().as_bytes());
        let mut first = [0u8; 8];
        first.copy_from_slice(&digest[..8]);
        (u64::from_le_bytes(first) % self.count as u64) as usize == self.index
    }

    /// This shard's episodes of a dataset input holding `episodes`: the `index`-th of `count`
    /// contiguous ranges whose lengths differ by at most one.
    pub fn episode_range(&self, episodes: usize) -> Range<usize> {
        let at = |i: usize| i * episodes / self.count;
        at(self.index)..at(self.index + 1)
    }

    /// What the manifest records.
    pub fn record(&self) -> ShardRecord {
        ShardRecord {
            index: self.index,
            count: self.count,
        }
    }
}

/// `I/N`, `env` or `env/N`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShardArg {
    /// Given on the command line.
    Fixed(Shard),
    /// From the job array's environment, with the count when given.
    Env(Option<usize>),
}

impl FromStr for ShardArg {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<ShardArg, String> {
        let (head, count) = match text.split_once('/') {
            Some((head, count)) => (head, Some(count)),
            None => (text, None),
        };
        let count = count
            .map(|c| {
                c.parse::<usize>()
                    .map_err(|_| format!("`{text}`: the count `{c}` is not a whole number"))
            })
            .transpose()?;
        if head == "env" {
            return Ok(ShardArg::Env(count));
        }
        let index = head
            .parse::<usize>()
            .map_err(|_| format!("`{text}` is not I/N (0-based shard I of N), env or env/N"))?;
        let count = count.ok_or(format!("`{text}`: give the count too, as I/N"))?;
        Shard::new(index, count).map(ShardArg::Fixed)
    }
}

impl ShardArg {
    /// The shard, reading the environment for `env`.
    pub fn resolve(self) -> Result<Shard> {
        match self {
            ShardArg::Fixed(shard) => Ok(shard),
            ShardArg::Env(count) => Shard::from_env(count, |name| std::env::var(name).ok())
                .map_err(|message| Error::input("--shard", message)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_parse_and_refuse_what_is_not_a_shard() {
        assert_eq!(
            "2/7".parse::<ShardArg>(),
            Ok(ShardArg::Fixed(Shard { index: 2, count: 7 }))
        );
        assert_eq!("env".parse::<ShardArg>(), Ok(ShardArg::Env(None)));
        assert_eq!("env/8".parse::<ShardArg>(), Ok(ShardArg::Env(Some(8))));
        for bad in ["7/7", "1/0", "1", "a/2", "1/b", ""] {
            assert!(bad.parse::<ShardArg>().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn job_arrays_give_their_index_and_count() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |name: &str| {
                pairs
                    .iter()
                    .find(|(k, _)| *k == name)
                    .map(|(_, v)| v.to_string())
            }
        };
        let slurm = env(&[
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "8"),
        ]);
        assert_eq!(
            Shard::from_env(None, slurm),
            Ok(Shard { index: 4, count: 8 })
        );
        let k8s = env(&[("JOB_COMPLETION_INDEX", "3")]);
        assert_eq!(
            Shard::from_env(Some(4), k8s),
            Ok(Shard { index: 3, count: 4 })
        );
        assert!(Shard::from_env(None, k8s).is_err());
        assert!(Shard::from_env(None, env(&[])).is_err());
    }

    #[test]
    fn every_episode_and_log_goes_to_exactly_one_shard() {
        for count in [1, 2, 3, 7] {
            let shards: Vec<Shard> = (0..count)
                .map(|i| Shard::new(i, count).expect("shard"))
                .collect();
            for episodes in [0, 1, 6, 206] {
                let ranges: Vec<_> = shards.iter().map(|s| s.episode_range(episodes)).collect();
                assert_eq!(ranges[0].start, 0);
                assert_eq!(ranges[count - 1].end, episodes);
                assert!(ranges.windows(2).all(|w| w[0].end == w[1].start));
                assert!(ranges.iter().all(|r| r.len() + 1 >= episodes / count));
            }
            for log in 0..50 {
                let path = format!("logs/episode_{log:06}.mcap");
                let takers = shards.iter().filter(|s| s.takes_log(Path::new(&path)));
                assert_eq!(takers.count(), 1, "{path}");
            }
        }
        // Adding logs moves none: a log's shard depends on its path and the count alone.
        let shard = Shard::new(1, 4).expect("shard");
        let taken: Vec<bool> = (0..40)
            .map(|i| shard.takes_log(Path::new(&format!("logs/episode_{i:06}.mcap"))))
            .collect();
        assert!(taken.iter().any(|t| *t) && !taken.iter().all(|t| *t));
    }
}
