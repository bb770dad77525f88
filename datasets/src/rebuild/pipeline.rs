//! The pipeline file of `dpdata rebuild`: which inputs, which configs, where the builds go.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Deserialize;

/// Builds kept under `ROOT/builds` unless the file says otherwise.
const DEFAULT_KEEP: usize = 3;

/// `pipeline.toml`, as written (paths relative to its folder).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PipelineFile {
    /// Input paths and globs (`logs/*.mcap`); a folder of MCAP files stands for its files.
    inputs: Vec<String>,
    /// The ingest config (`dpdata.toml`); the defaults when absent.
    config: Option<PathBuf>,
    /// An augment config run over every build.
    augment: Option<PathBuf>,
    /// The output root: `builds/`, `current`, `cache/`, `history.jsonl`.
    root: PathBuf,
    /// Complete builds kept (the current one included).
    keep: Option<usize>,
}

/// A pipeline with its paths resolved.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The pipeline file.
    pub file: PathBuf,
    /// Input patterns, joined to the file's folder.
    pub patterns: Vec<PathBuf>,
    /// The ingest config file.
    pub config: Option<PathBuf>,
    /// The augment config file.
    pub augment: Option<PathBuf>,
    /// The output root.
    pub root: PathBuf,
    /// Complete builds kept.
    pub keep: usize,
}

impl Pipeline {
    /// Reads `path`; its relative paths are taken from its folder (made absolute).
    pub fn read(path: &Path) -> anyhow::Result<Pipeline> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read the pipeline file", path.display()))?;
        let file: PipelineFile = toml::from_str(&text)
            .with_context(|| format!("{}: not a pipeline file", path.display()))?;
        let folder = std::path::absolute(path)
            .with_context(|| format!("{}", path.display()))?
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        if file.inputs.is_empty() {
            anyhow::bail!("{}: `inputs` is empty", path.display());
        }
        let keep = file.keep.unwrap_or(DEFAULT_KEEP);
        if keep == 0 {
            anyhow::bail!(
                "{}: `keep` must be at least 1 (the current build)",
                path.display()
            );
        }
        Ok(Pipeline {
            file: path.to_path_buf(),
            patterns: file.inputs.iter().map(|p| folder.join(p)).collect(),
            config: file.config.map(|c| folder.join(c)),
            augment: file.augment.map(|a| folder.join(a)),
            root: folder.join(file.root),
            keep,
        })
    }

    /// Every input, in pattern order and name order within a pattern: a glob's matches, a folder of
    /// MCAP files' files, any other path as it is. A pattern that matches nothing is an error.
    pub fn inputs(&self) -> anyhow::Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        for pattern in &self.patterns {
            let text = pattern.to_string_lossy();
            let matched: Vec<PathBuf> = if text.contains(['*', '?', '[']) {
                let mut paths = glob::glob(&text)
                    .with_context(|| {
                        format!("{}: input `{text}` is not a glob", self.file.display())
                    })?
                    .filter_map(std::result::Result::ok)
                    .collect::<Vec<_>>();
                paths.sort();
                paths
            } else {
                vec![pattern.clone()]
            };
            if matched.is_empty() {
                anyhow::bail!("{}: input `{text}` matches nothing", self.file.display());
            }
            for path in matched {
                match dpdata_ingest::logs::files_in(&path).ok().flatten() {
                    Some(files) if path.is_dir() => out.extend(files),
                    _ => out.push(path),
                }
            }
        }
        Ok(out)
    }
}
