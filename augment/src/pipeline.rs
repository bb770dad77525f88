//! `dpdata augment`: a dpdata dataset -> its episodes plus the new ones each step makes (validated in a
//! simulator when asked) -> a new dpdata dataset written by the same writer as ingest, with frames,
//! images, chunks and stats recomputed over the whole set and every new episode's lineage.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use dpdata_modes::episodes::{EpisodeModes, ModeModel};
use dpdata_modes::kmeans::normalized_entropy;
use dpdata_schemas::config::ChunkConfig;
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::manifest::{Lineage, Manifest};
use dpdata_schemas::path_spec::PathSpec;
use dpdata_schemas::selection::EpisodeSelection;
use dpdata_schemas::{DatasetSpec, DatasetWriter, Episode, Provenance};
use rayon::prelude::*;
use serde_json::json;

use crate::augmentor::{seed_of, Augmentor, Derived};
use crate::balance::Balance;
use crate::config::{AugmentConfig, StepConfig};
use crate::erase::Erase;
use crate::mirror::Mirror;
use crate::perturb::Perturb;
use crate::report::{AugmentReport, ModeShift, PathDims, StepHead, StepReport};
use crate::validate::{Validator, ValidatorKind, Verdict};
use crate::{Error, Result};

/// What to augment and where to write it.
#[derive(Debug, Clone)]
pub struct AugmentRequest {
    /// The source dpdata dataset (never modified).
    pub dataset: PathBuf,
    /// The dataset folder to create.
    pub out: PathBuf,
    /// The steps.
    pub config: AugmentConfig,
    /// The simulator new episodes are replayed in.
    pub validate: Option<ValidatorKind>,
    /// Keep episodes that fail validation (flagged `validated = false`) instead of dropping them.
    pub keep_invalid: bool,
    /// Replace an existing dataset at `out`.
    pub overwrite: bool,
    /// What evaluates the steps' `where` predicates over the source dataset's episodes.
    pub query: Option<Arc<dyn EpisodeQuery>>,
}

/// Chooses the source dataset's episodes by a predicate (the CLI's polars episode table).
pub trait EpisodeQuery: Send + Sync + std::fmt::Debug {
    /// The indices of the episodes matching `predicate`, ascending.
    fn episodes(&self, predicate: &str) -> std::result::Result<Vec<usize>, QueryError>;
}

/// Why an [`EpisodeQuery`] could not answer a predicate (one that does not parse, or names a
/// column the episode table does not have): the query engine's own message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct QueryError(pub String);

/// One compiled step.
enum Step {
    /// New episodes from each selected episode.
    Transform {
        augmentor: Box<dyn Augmentor>,
        selection: Option<EpisodeSelection>,
        /// Erase: the upper edge of its area histogram.
        max_area: Option<f64>,
    },
    /// New episodes and weights for the modes the set lacks.
    Balance(Box<Balance>),
}

fn compile(
    config: &AugmentConfig,
    spec: &DatasetSpec,
    chunks: &ChunkConfig,
    query: Option<&dyn EpisodeQuery>,
) -> Result<Vec<Step>> {
    config
        .steps
        .iter()
        .enumerate()
        .map(|(i, step)| {
            let selection = step
                .episodes()
                .map(|text| {
                    text.parse::<EpisodeSelection>()
                        .map_err(|message| Error::Step {
                            step: i,
                            kind: step.kind(),
                            key: "episodes".into(),
                            message,
                        })
                })
                .transpose()?;
            let selection = match (selection, step.filter()) {
                (selection, None) => selection,
                (_, Some(predicate)) => {
                    let error = |message: String| Error::Step {
                        step: i,
                        kind: step.kind(),
                        key: "where".into(),
                        message,
                    };
                    let query = query.ok_or_else(|| {
                        error("`where` needs the episode table: run the step through `dpdata augment`".into())
                    })?;
                    let chosen = query
                        .episodes(predicate)
                        .map_err(|e| error(e.to_string()))?;
                    if chosen.is_empty() {
                        return Err(error(format!("no episode matches `{predicate}`")));
                    }
                    Some(EpisodeSelection(chosen))
                }
            };
            let (augmentor, max_area): (Box<dyn Augmentor>, _) = match step {
                StepConfig::Mirror(m) => (Box::new(Mirror::compile(i, m, spec)?), None),
                // Rounding the box's sides can take its area a little past `scale`.
                StepConfig::Erase(e) => (
                    Box::new(Erase::compile(i, e, spec)?),
                    Some((e.scale[1] * 1.25).min(1.0)),
                ),
                StepConfig::Perturb(p) => (Box::new(Perturb::compile(i, p, spec, chunks)?), None),
                StepConfig::Balance(b) => {
                    return Ok(Step::Balance(Box::new(Balance::compile(
                        i, b, spec, chunks,
                    )?)))
                }
            };
            Ok(Step::Transform {
                augmentor,
                selection,
                max_area,
            })
        })
        .collect()
}

fn same_folder(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// The 2-D path the mode report clusters: the state dims relative actions are taken against, else the
/// first two dims of `observation.state`.
fn path_dims(spec: &DatasetSpec, manifest: &Manifest) -> Option<PathDims> {
    let chunks = &manifest.config.chunks;
    let index = spec.feature_index(&chunks.relative_to)?;
    let width = spec.features[index].vector_dim()?;
    let dims = match chunks.state_dims.as_deref() {
        Some([a, b, ..]) => [*a, *b],
        _ => [0, 1],
    };
    (dims[1] < width).then(|| PathDims {
        index,
        name: chunks.relative_to.clone(),
        dims,
    })
}

/// Runs the steps over the dataset and writes the result (staged, then renamed into place).
pub fn augment(request: &AugmentRequest) -> Result<AugmentReport> {
    request.config.validate()?;
    if same_folder(&request.dataset, &request.out) {
        return Err(dpdata_schemas::Error::format(
            &request.out,
            "is the source dataset: augment writes a new dataset and never edits its source; give another --out",
        )
        .into());
    }
    let manifest = Manifest::of_dataset(&request.dataset)?;
    let source = LeRobotDataset::open(&request.dataset)?;
    let spec = source.spec.clone();
    let steps = compile(
        &request.config,
        &spec,
        &manifest.config.chunks,
        request.query.as_deref(),
    )?;
    let saved_modes = EpisodeModes::read(&request.dataset)?;
    let mut validator = request
        .validate
        .map(|kind| kind.open(&spec, &manifest.config.chunks))
        .transpose()?;
    let writer = DatasetWriter::create(
        &request.out,
        spec.clone(),
        Some(&manifest.config.chunks),
        request.overwrite,
    )?
    // Cameras stay stored as the source stores them (PNG, or video re-encoded).
    .with_output(&manifest.config.output)?;

    let mut episodes = Vec::with_capacity(source.episodes.len());
    source.read_episodes(0, |episode| {
        episodes.push(episode);
        Ok::<(), Error>(())
    })?;
    let mut lineages: Vec<Lineage> = Vec::with_capacity(episodes.len());
    for (i, episode) in episodes.iter_mut().enumerate() {
        let entry = manifest.episodes.iter().find(|e| e.episode_index == i);
        if let Some(entry) = entry {
            episode.origin = entry.origin.clone();
        }
        lineages.push(entry.map_or_else(Lineage::original, |e| e.lineage.clone()));
    }
    let path = path_dims(&spec, &manifest);
    let before = path.as_ref().map(|p| p.shares(&spec, &episodes));

    let mut reports = Vec::new();
    let mut weights: Option<Vec<f64>> = None;
    let mut balanced: Option<ModeModel> = None;
    for (index, step) in steps.iter().enumerate() {
        let (augmentor, selection, max_area) = match step {
            Step::Transform {
                augmentor,
                selection,
                max_area,
            } => (augmentor, selection, *max_area),
            Step::Balance(balance) => {
                let refs: Vec<&Episode> = episodes.iter().collect();
                let default_path = path.as_ref().map(|p| PathSpec {
                    feature: p.name.clone(),
                    dims: p.dims.to_vec(),
                });
                let modes = balance.modes(&spec, &refs, saved_modes.as_ref(), default_path)?;
                let episodes_in = episodes.len();
                let outcome = balance.run(
                    &spec,
                    &episodes,
                    &modes,
                    validator.as_deref_mut(),
                    request.config.seed,
                )?;
                reports.push(StepReport::of_balance(index, episodes_in, &outcome));
                for generated in outcome.generated {
                    lineages.push(Lineage {
                        kind: generated.kind.into(),
                        parent: Some(generated.parent),
                        params: Some(generated.derived.params),
                        seed: generated.derived.seed,
                        validated: generated.validated,
                    });
                    if let (Some(w), None) = (weights.as_mut(), outcome.weights.as_ref()) {
                        w.push(w[generated.parent]);
                    }
                    episodes.push(generated.derived.episode);
                }
                if let Some(new) = outcome.weights {
                    weights = Some(new);
                }
                balanced = Some(modes.model);
                continue;
            }
        };
        let kind = augmentor.kind();
        let available: Vec<usize> = (0..episodes.len()).collect();
        let selected = match selection {
            Some(selection) => {
                selection
                    .check(&available, "the dataset")
                    .map_err(|e| Error::Step {
                        step: index,
                        kind,
                        key: "episodes".into(),
                        message: e.to_string(),
                    })?;
                selection.0.clone()
            }
            None => available,
        };
        let derived: Vec<(usize, Derived)> = selected
            .par_iter()
            .map(|&parent| {
                let seed = seed_of(&[request.config.seed, index as u64, parent as u64]);
                augmentor
                    .derive(&episodes[parent], parent, seed)
                    .map(|all| all.into_iter().map(|d| (parent, d)).collect::<Vec<_>>())
            })
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .flatten()
            .collect();
        let checked: Vec<Option<Verdict>> = match validator.as_mut() {
            Some(v) => check(v.as_mut(), &derived)?,
            None => vec![None; derived.len()],
        };
        let verdicts: Vec<Option<bool>> = checked
            .iter()
            .map(|v| v.as_ref().map(|v| v.valid))
            .collect();
        let episodes_in = episodes.len();
        let mut dropped = 0;
        let mut measures = Vec::with_capacity(derived.len());
        for ((parent, d), verdict) in derived.into_iter().zip(checked) {
            measures.push(d.measures);
            let valid = verdict.as_ref().map(|v| v.valid);
            if valid == Some(false) && !request.keep_invalid {
                dropped += 1;
                continue;
            }
            let mut params = d.params;
            if let (Some(verdict), Some(object)) = (verdict, params.as_object_mut()) {
                object.insert("validation".into(), verdict.detail);
            }
            if let Some(w) = weights.as_mut() {
                w.push(w[parent]);
            }
            lineages.push(Lineage {
                kind: kind.into(),
                parent: Some(parent),
                params: Some(params),
                seed: d.seed,
                validated: valid,
            });
            episodes.push(d.episode);
        }
        reports.push(StepReport::new(
            StepHead {
                step: index,
                kind,
                episodes_in,
                selected: selected.len(),
            },
            &measures,
            &verdicts,
            dropped,
            max_area,
        ));
    }

    let modes = match (&path, before) {
        (Some(path), Some(before)) => {
            let after = path.shares(&spec, &episodes);
            Some(ModeShift {
                path: path.label(),
                entropy_before: normalized_entropy(&before),
                entropy_after: normalized_entropy(&after),
                before,
                after,
            })
        }
        _ => None,
    };
    let frames = episodes.iter().map(|e| e.length).sum();
    let mut report = AugmentReport {
        source: request.dataset.display().to_string(),
        validator: validator.as_ref().map(|v| v.name()),
        steps: reports,
        episodes: episodes.len(),
        frames,
        chunk_rows: 0,
        modes,
    };
    let final_modes = balanced
        .map(|model| {
            let refs: Vec<&Episode> = episodes.iter().collect();
            model.label_all(&spec, &refs)
        })
        .transpose()?;
    let mut writer = writer;
    if let Some(weights) = weights {
        writer.weigh_episodes(weights)?;
    }
    writer.write_episodes(episodes)?;
    let mut seeds = manifest.seeds.clone();
    seeds.insert("augment".into(), request.config.seed);
    let provenance = Provenance {
        config: manifest.config.clone(),
        inputs: manifest.inputs.clone(),
        seeds,
        report: json!({ "augment": report }),
        lineages,
        augment: Some(json!({
            "config": request.config,
            "config_hash": request.config.hash(),
            "source": {
                "path": request.dataset.display().to_string(),
                "config_hash": manifest.config_hash,
                "episodes": manifest.episodes.len(),
            },
            "validator": request.validate.map(ValidatorKind::name),
            "keep_invalid": request.keep_invalid,
        })),
        shard: None,
    };
    let written = writer.finish(Some(provenance))?;
    report.chunk_rows = written.chunk_rows;
    if let Some(modes) = final_modes {
        modes.write(&written.path)?;
    }
    Ok(report)
}

/// Validates new episodes in batches (one crossing into the simulator each).
fn check(
    validator: &mut dyn Validator,
    derived: &[(usize, Derived)],
) -> Result<Vec<Option<Verdict>>> {
    let mut verdicts = Vec::with_capacity(derived.len());
    for batch in derived.chunks(64) {
        let episodes: Vec<&Episode> = batch.iter().map(|(_, d)| &d.episode).collect();
        verdicts.extend(validator.check(&episodes)?.into_iter().map(Some));
    }
    Ok(verdicts)
}
