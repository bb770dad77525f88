//! `dpdata ingest`: inputs -> planned features -> episodes -> a dpdata dataset, with a report.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use dpdata_schemas::config::Config;
use dpdata_schemas::dataset::write_empty_shard;
use dpdata_schemas::lerobot::PreparedEpisode;
use dpdata_schemas::manifest::{fingerprint, InputRecord};
use dpdata_schemas::{DatasetSpec, DatasetWriter, Episode, EpisodeOrigin, Provenance};
use rayon::prelude::*;

use crate::kind::SourceKind;
use crate::logs::source::{LogSource, LOG_BATCH};
use crate::logs::{self, Collected, LogPlan};
use crate::mapping::{plan, PlannedFeature, SourceColumn};
use crate::report::{
    describe_skipped, IngestReport, InputReport, InputReportsWriter, SkippedInput,
};
use crate::shard::Shard;
use crate::source::{self, ArraySource, EpisodeRead, EpisodeSelection, RawEpisode};
use crate::{Error, Result};

/// What to ingest, and where.
#[derive(Debug, Clone)]
pub struct IngestRequest {
    /// Input files or folders, in episode order.
    pub inputs: Vec<PathBuf>,
    /// Forces the kind of every input instead of detecting it.
    pub kind: Option<SourceKind>,
    /// The config.
    pub config: Config,
    /// The dataset folder to create.
    pub out: PathBuf,
    /// Replace an existing dataset at `out`.
    pub overwrite: bool,
    /// Skip an input that cannot be read (named in the report with its error) instead of failing.
    pub keep_going: bool,
    /// Write only this shard of the ingest (`dpdata merge` of every shard gives the whole).
    pub shard: Option<Shard>,
    /// Which source episodes of a dataset input are read, and how far (`dpdata check --repair`).
    pub selection: EpisodeSelection,
}

enum Opened {
    /// A source of named arrays (LeRobot, zarr).
    Arrays(Box<dyn ArraySource>),
    /// A log (MCAP, bag): topics mapped to features.
    Log(LogSource),
}

struct PreparedInput {
    path: PathBuf,
    /// Its place in the ingest's whole list of inputs (before sharding and skips).
    position: usize,
    /// A shard's episodes of a dataset input (all when `None`).
    episodes: Option<std::ops::Range<usize>>,
    kind: SourceKind,
    opened: Opened,
    plan: Vec<PlannedFeature>,
    spec: DatasetSpec,
    warnings: Vec<String>,
}

/// Opens one input; a log takes the plan of the logs before it (`log_plan`).
fn prepare(
    path: &Path,
    kind: Option<SourceKind>,
    config: &Config,
    log_plan: &mut Option<Arc<LogPlan>>,
) -> Result<PreparedInput> {
    let kind = match kind {
        Some(kind) => kind,
        None => SourceKind::detect(path)?,
    };
    let Some(source) = source::open_arrays(path, kind, config)? else {
        // The spec's features are filled in from the first log's messages.
        let (log, spec) = LogSource::open(path, kind, config, log_plan)?;
        return Ok(PreparedInput {
            path: path.to_path_buf(),
            position: 0,
            episodes: None,
            kind,
            opened: Opened::Log(log),
            plan: Vec::new(),
            spec,
            warnings: Vec::new(),
        });
    };
    let (arrays, source_fps) = (source.arrays(), source.fps());
    let (robot_type, warnings) = (source.robot_type(), source.warnings());
    let opened = Opened::Arrays(source);
    let fps = match (config.fps, source_fps) {
        (Some(fps), Some(source)) if fps != source => {
            return Err(Error::input(
                path,
                format!("config fps = {fps} but the input is recorded at {source} fps; resampling a LeRobot input is not supported, so unset fps or set it to {source}"),
            ))
        }
        (Some(fps), _) => fps,
        (None, Some(source)) => source,
        (None, None) => return Err(Error::input(path, "the input has no frame rate: set `fps` in the config (Push-T: fps = 10)")),
    };
    let plan = plan(config, &arrays, path)?;
    let spec = DatasetSpec {
        fps,
        robot_type: config.robot_type.clone().or(robot_type),
        features: plan.iter().map(|p| p.spec.clone()).collect(),
    };
    Ok(PreparedInput {
        path: path.to_path_buf(),
        position: 0,
        episodes: None,
        kind,
        opened,
        plan,
        spec,
        warnings,
    })
}

/// Assembles one episode of `input` from its source columns and checks it against the input's spec.
fn build_episode(
    input: &PreparedInput,
    columns: &[(String, SourceColumn)],
    length: usize,
    task: String,
    origin: EpisodeOrigin,
    context: &str,
) -> Result<Episode> {
    let built = input
        .plan
        .iter()
        .map(|feature| {
            let sources = feature
                .parts
                .iter()
                .map(|(array, _)| {
                    columns
                        .iter()
                        .find(|(name, _)| name == array)
                        .map(|(_, c)| c)
                        .ok_or_else(|| Error::input(context, format!("no column `{array}`")))
                })
                .collect::<Result<Vec<_>>>()?;
            feature.build(length, &sources, context)
        })
        .collect::<Result<Vec<_>>>()?;
    let episode = Episode {
        task,
        length,
        columns: built,
        origin,
    };
    episode.validate(&input.spec, context)?;
    Ok(episode)
}

/// An array source's episodes, built from its columns by the input's mapping and written in order.
fn array_episodes(
    source: &dyn ArraySource,
    input: &PreparedInput,
    index: usize,
    config: &Config,
    writer: &mut DatasetWriter,
    report: &mut InputReport,
    keep_going: bool,
) -> Result<()> {
    let mut needed: Vec<String> = input
        .plan
        .iter()
        .flat_map(|p| p.parts.iter().map(|(a, _)| a.clone()))
        .collect();
    needed.sort();
    needed.dedup();
    let default_task = config.task.clone().unwrap_or_else(|| "default".into());
    let build = |raw: RawEpisode| -> Result<Episode> {
        let context = format!(
            "{} episode {}",
            input.path.display(),
            raw.origin.source_episode
        );
        let task = raw.task.unwrap_or_else(|| default_task.clone());
        build_episode(input, &raw.columns, raw.length, task, raw.origin, &context)
    };
    let read = EpisodeRead {
        index,
        needed: &needed,
        range: input.episodes.clone(),
        keep_going,
    };
    let left_out = source.episodes(&read, &build, &mut |episodes| {
        report.episodes += episodes.len();
        report.frames += episodes.iter().map(|e| e.length).sum::<usize>();
        writer.write_episodes(episodes).map_err(Error::from)
    })?;
    report.warnings.extend(left_out);
    Ok(())
}

/// What a config makes of one input, its frames unread (`dpdata config check --input`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct InputCheck {
    /// The input.
    pub path: String,
    /// The inputs it stands for (a folder of logs: its files).
    pub files: usize,
    /// Its kind (the first file's, for a folder of logs).
    pub kind: &'static str,
    /// The features the config maps it to (a dataset input's in dataset order, a log's by name).
    pub features: Vec<String>,
    /// Its episodes and their chunk rows, when its metadata says (a dataset input; logs are cut
    /// into episodes as they are read).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub episodes: Option<EpisodeWindows>,
}

/// A dataset input's episodes against the config's window.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeWindows {
    /// Episodes.
    pub count: usize,
    /// Frames of the longest.
    pub longest: usize,
    /// Chunk rows the config's window cuts from them.
    pub chunk_rows: usize,
}

/// Opens `path` as an ingest with `config` would (the mapping planned against its arrays or its
/// first log's topics) and, for a dataset input, counts the chunk rows the window cuts from its
/// episodes: a window longer than every episode is an error naming `chunks.pred_horizon`.
pub fn check_input(path: &Path, kind: Option<SourceKind>, config: &Config) -> Result<InputCheck> {
    config.validate()?;
    // A folder of logs stands for its files, as in an ingest: the plan is the first one's.
    let files = expand_inputs(&[path.to_path_buf()], kind)?;
    let first = files
        .first()
        .ok_or_else(|| Error::input(path, "no inputs in this folder"))?;
    let input = prepare(first, kind, config, &mut None)?;
    let episodes = match &input.opened {
        Opened::Arrays(source) => {
            let lengths = source.episode_lengths();
            let c = &config.chunks;
            // diffusion_policy's windows: To - 1 frames padded before, Ta - 1 after, each at most
            // Tp - 1 (schemas::chunk::sampler::create_indices, counted here).
            let tp = c.pred_horizon;
            let (before, after) = (
                (c.obs_horizon - 1).min(tp - 1),
                (c.action_horizon - 1).min(tp - 1),
            );
            let chunk_rows = lengths
                .iter()
                .map(|l| (l + before + after + 1).saturating_sub(tp))
                .sum();
            let longest = lengths.iter().copied().max().unwrap_or(0);
            if chunk_rows == 0 && longest > 0 {
                return Err(dpdata_schemas::Error::config(
                    "chunks.pred_horizon",
                    format!(
                        "a window of {tp} frames ({} padded before, {} after) is longer than \
                         every episode of {} (the longest has {longest} frames): no chunk rows",
                        before,
                        after,
                        path.display()
                    ),
                )
                .into());
            }
            Some(EpisodeWindows {
                count: lengths.len(),
                longest,
                chunk_rows,
            })
        }
        Opened::Log(_) => None,
    };
    Ok(InputCheck {
        path: path.display().to_string(),
        files: files.len(),
        kind: input.kind.as_str(),
        // A log's features take their sizes from its messages when it is read: by the config's names.
        features: match input.opened {
            Opened::Arrays(_) => input.spec.features.iter().map(|f| f.name.clone()).collect(),
            Opened::Log(_) => config.features.keys().cloned().collect(),
        },
        episodes,
    })
}

/// Ingests every input into one dataset at `request.out` (written aside, then renamed into place).
pub fn ingest(request: &IngestRequest) -> Result<IngestReport> {
    if request.inputs.is_empty() {
        return Err(Error::input(&request.out, "no inputs given"));
    }
    request.config.validate()?;
    let inputs = expand_inputs(&request.inputs, request.kind)?;
    let mut skipped = Vec::new();
    let mut prepared = Vec::with_capacity(inputs.len());
    let mut log_plan = None;
    for (position, path) in inputs.iter().enumerate() {
        if let Some(shard) = &request.shard {
            let kind = request.kind.map_or_else(|| SourceKind::detect(path), Ok);
            if kind.is_ok_and(|k| k.is_log()) && !shard.takes_log(path) {
                continue;
            }
        }
        match prepare(path, request.kind, &request.config, &mut log_plan) {
            Ok(mut input) => {
                input.position = position;
                if !request.selection.is_all() {
                    match &mut input.opened {
                        Opened::Arrays(source) => source.select(&request.selection)?,
                        Opened::Log(_) => {
                            return Err(Error::input(path, "a log cannot select episodes"))
                        }
                    }
                }
                if let (Some(shard), Opened::Arrays(source)) = (&request.shard, &input.opened) {
                    input.episodes = Some(shard.episode_range(source.episode_count()));
                }
                prepared.push(input);
            }
            Err(e) if request.keep_going => skipped.push(SkippedInput::new(path, &e)),
            Err(e) => return Err(e),
        }
    }
    let first_log = fill_log_specs(
        &mut prepared,
        &request.config,
        request.keep_going,
        &mut skipped,
    )?;
    if prepared.is_empty() {
        if let (Some(shard), true) = (&request.shard, skipped.is_empty()) {
            return empty_shard(request, *shard);
        }
        return Err(Error::input(
            &inputs[0],
            format!("no input could be read: {}", describe_skipped(&skipped)),
        ));
    }
    let spec = prepared[0].spec.clone();
    if let Some(other) = prepared
        .iter()
        .find(|p| p.spec.features != spec.features || p.spec.fps != spec.fps)
    {
        return Err(Error::input(
            &other.path,
            format!(
                "its features or fps differ from those of {}: every input of one dataset must map to the same features",
                prepared[0].path.display()
            ),
        ));
    }
    let writer = DatasetWriter::create(
        &request.out,
        spec,
        Some(&request.config.chunks),
        request.overwrite,
    )?
    .with_output(&request.config.output)?;
    // Inputs are hashed for the manifest on a thread of their own while the episodes are written.
    let (fingerprints, written) = std::thread::scope(|scope| {
        let hashing = scope.spawn(|| {
            prepared
                .iter()
                .map(|p| fingerprint(&p.path))
                .collect::<dpdata_schemas::Result<Vec<_>>>()
        });
        let written = write_inputs(
            &prepared,
            &request.config,
            writer,
            first_log,
            request.keep_going,
        );
        (hashing.join(), written)
    });
    let (writer, reports, failed) = written?;
    skipped.extend(failed);
    let fingerprints =
        fingerprints.map_err(|_| Error::input(&request.out, "hashing the inputs failed"))??;
    let records = prepared
        .iter()
        .zip(fingerprints)
        .map(|(p, (size, sha256))| InputRecord {
            path: p.path.display().to_string(),
            kind: p.kind.as_str().into(),
            size,
            sha256,
            position: request.shard.map(|_| p.position),
        })
        .collect();
    let episodes = reports.episodes();
    if episodes == 0 {
        let why = if skipped.is_empty() {
            String::new()
        } else {
            format!(" (skipped: {})", describe_skipped(&skipped))
        };
        return Err(Error::input(
            &prepared[0].path,
            format!("no episode with frames in any input{why}"),
        ));
    }
    let frames = reports.frames();
    let mut report = IngestReport {
        inputs: reports.finish()?,
        episodes,
        frames,
        chunk_rows: 0,
        skipped,
    };
    let provenance = Provenance {
        config: request.config.clone(),
        inputs: records,
        seeds: Default::default(),
        report: &mut report,
        lineages: Vec::new(),
        augment: None,
        shard: request.shard.map(|s| s.record()),
    };
    writer.finish(Some(provenance))?;
    Ok(report)
}

/// A shard that holds none of the inputs: its manifest and an empty report, so the merge takes it.
fn empty_shard(request: &IngestRequest, shard: Shard) -> Result<IngestReport> {
    let mut report = IngestReport {
        inputs: InputReportsWriter::new()?.finish()?,
        episodes: 0,
        frames: 0,
        chunk_rows: 0,
        skipped: Vec::new(),
    };
    let provenance = Provenance {
        config: request.config.clone(),
        inputs: Vec::new(),
        seeds: Default::default(),
        report: &mut report,
        lineages: Vec::new(),
        augment: None,
        shard: Some(shard.record()),
    };
    write_empty_shard(&request.out, request.overwrite, provenance)?;
    Ok(report)
}

/// Folders of MCAP files (split bags, one file per episode) become their files, in name order.
fn expand_inputs(inputs: &[PathBuf], kind: Option<SourceKind>) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for input in inputs {
        let folder_of_logs = input.is_dir()
            && matches!(kind, None | Some(SourceKind::Mcap))
            && SourceKind::detect(input).is_err();
        match folder_of_logs
            .then(|| logs::files_in(input))
            .transpose()?
            .flatten()
        {
            Some(files) => out.extend(files),
            None => out.push(input.clone()),
        }
    }
    Ok(out)
}

/// Reads the first log input and gives every log input the feature specs its messages show; the
/// first log's collection is kept so it is not read twice. With `keep_going`, a first log that cannot
/// be read is skipped (and the next one tried).
fn fill_log_specs(
    prepared: &mut Vec<PreparedInput>,
    config: &Config,
    keep_going: bool,
    skipped: &mut Vec<SkippedInput>,
) -> Result<Option<Collected>> {
    loop {
        let Some(first) = prepared
            .iter()
            .position(|p| matches!(p.opened, Opened::Log(_)))
        else {
            return Ok(None);
        };
        let Opened::Log(log) = &prepared[first].opened else {
            return Ok(None);
        };
        let path = prepared[first].path.clone();
        let features = log.read(config).and_then(|collected| {
            let features = log.feature_specs(&collected)?;
            Ok((collected, features))
        });
        match features {
            Ok((collected, features)) => {
                for input in prepared.iter_mut() {
                    if matches!(input.opened, Opened::Log(_)) {
                        input.spec.features = features.clone();
                    }
                }
                return Ok(Some(collected));
            }
            Err(e) if keep_going => {
                skipped.push(SkippedInput::new(&path, &e));
                prepared.remove(first);
            }
            Err(e) => return Err(e),
        }
    }
}

/// Streams every input's episodes into the writer, in input order. With `keep_going`, a log that
/// cannot be read or cut into episodes is left out (its episodes are built before any is written) and
/// returned with its error; a LeRobot or zarr input leaves out each episode that cannot be read or
/// built, named in its report's warnings (its episodes are written as they are read).
fn write_inputs(
    prepared: &[PreparedInput],
    config: &Config,
    mut writer: DatasetWriter,
    mut first_log: Option<Collected>,
    keep_going: bool,
) -> Result<(DatasetWriter, InputReportsWriter, Vec<SkippedInput>)> {
    let mut reports = InputReportsWriter::new()?;
    let mut skipped = Vec::new();
    let mut index = 0;
    while index < prepared.len() {
        let input = &prepared[index];
        if matches!(input.opened, Opened::Log(_)) {
            let end = prepared[index..]
                .iter()
                .position(|p| !matches!(p.opened, Opened::Log(_)))
                .map_or(prepared.len(), |n| index + n);
            let run = LogRun {
                prepared,
                inputs: index..end,
                config,
                keep_going,
            };
            run.write(&mut writer, first_log.take(), &mut reports, &mut skipped)?;
            index = end;
            continue;
        }
        let mut report = InputReport {
            path: input.path.display().to_string(),
            kind: input.kind,
            episodes: 0,
            frames: 0,
            warnings: input.warnings.clone(),
            truncated: false,
            log: None,
        };
        match &input.opened {
            Opened::Arrays(source) => array_episodes(
                source.as_ref(),
                input,
                index,
                config,
                &mut writer,
                &mut report,
                keep_going,
            )?,
            Opened::Log(_) => unreachable!("log inputs are handled above"),
        }
        reports.push(&report)?;
        index += 1;
    }
    Ok((writer, reports, skipped))
}

/// A run of consecutive log inputs: files are read and cut into episodes in parallel batches of
/// [`LOG_BATCH`] while the batch before is written, in input order.
struct LogRun<'a> {
    prepared: &'a [PreparedInput],
    inputs: std::ops::Range<usize>,
    config: &'a Config,
    keep_going: bool,
}

impl LogRun<'_> {
    /// Writes the run's episodes; `first` is the first log's collection when it was read already.
    /// With `keep_going`, a log that fails is left out (named in `skipped`).
    fn write(
        &self,
        writer: &mut DatasetWriter,
        mut first: Option<Collected>,
        reports: &mut InputReportsWriter,
        skipped: &mut Vec<SkippedInput>,
    ) -> Result<()> {
        let prepared = self.prepared;
        let scratch = writer.scratch_folder().to_path_buf();
        let scratch = scratch.as_path();
        std::thread::scope(|scope| -> Result<()> {
            let (sender, batches) = std::sync::mpsc::sync_channel(1);
            scope.spawn(move || {
                for batch in self.inputs.clone().collect::<Vec<_>>().chunks(LOG_BATCH) {
                    let collected: Vec<Option<Collected>> =
                        batch.iter().map(|_| first.take()).collect();
                    let built: Vec<Result<(Vec<PreparedEpisode>, InputReport)>> = batch
                        .par_iter()
                        .zip(collected)
                        .map(|(&i, c)| {
                            let Opened::Log(log) = &prepared[i].opened else {
                                unreachable!("a log run holds only log inputs")
                            };
                            let (episodes, outcome) =
                                log.episodes(i, self.config, &prepared[i].spec, c, scratch)?;
                            let input = &prepared[i];
                            let report =
                                InputReport::of_log(&input.path, input.kind, &episodes, outcome);
                            Ok((episodes, report))
                        })
                        .collect();
                    let failed = !self.keep_going && built.iter().any(|b| b.is_err());
                    if sender.send((batch.to_vec(), built)).is_err() || failed {
                        break;
                    }
                }
            });
            for (batch, built) in batches {
                for (i, result) in batch.into_iter().zip(built) {
                    match result {
                        Ok((episodes, report)) => {
                            writer.write_prepared(episodes)?;
                            reports.push(&report)?;
                        }
                        Err(e) if self.keep_going => {
                            skipped.push(SkippedInput::new(&prepared[i].path, &e))
                        }
                        Err(e) => return Err(e),
                    }
                }
            }
            Ok(())
        })
    }
}
