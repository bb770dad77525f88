//! The requests both the commands and `dpdata rebuild` make, so that neither reaches into the
//! other: the ingest config of a file (or the defaults), and an augment request whose steps'
//! `where` predicates the source dataset's episode table answers.

use std::path::Path;
use std::sync::Arc;

use dpdata_augment::{AugmentConfig, AugmentRequest, EpisodeQuery, QueryError};
use dpdata_schemas::Config;

use crate::episode_table::EpisodeTable;

/// Loads an ingest config file, or the defaults without one.
pub fn ingest_config(file: Option<&Path>) -> anyhow::Result<Config> {
    Ok(match file {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    })
}

/// The steps' `where` predicates, answered by the source dataset's episode table.
struct TableQuery(EpisodeTable);

impl std::fmt::Debug for TableQuery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "the episode table of {}", self.0.dataset().display())
    }
}

impl EpisodeQuery for TableQuery {
    fn episodes(&self, predicate: &str) -> Result<Vec<usize>, QueryError> {
        self.0
            .episodes(Some(predicate))
            .map_err(|e| QueryError(format!("{e:#}")))
    }
}

/// The augment of `dataset` into `out` by the config file `config`, its `where` predicates answered
/// by the dataset's episode table (no simulator).
pub fn augment_request(
    dataset: &Path,
    out: &Path,
    config: &Path,
    overwrite: bool,
) -> anyhow::Result<AugmentRequest> {
    let config = AugmentConfig::load(config)?;
    let query: Option<Arc<dyn EpisodeQuery>> = if config.steps.iter().any(|s| s.filter().is_some())
    {
        Some(Arc::new(TableQuery(EpisodeTable::open(dataset)?)))
    } else {
        None
    };
    Ok(AugmentRequest {
        dataset: dataset.to_path_buf(),
        out: out.to_path_buf(),
        config,
        validate: None,
        keep_invalid: false,
        overwrite,
        query,
    })
}
