//! `kind = "balance"`: every episode's behaviour mode by one frozen model, then the under-covered
//! modes filled up to their target shares by the generators in order of trust:
//! - `mirror`: the configured mirror of episodes from the other modes, kept only when the mirrored
//!   episode is itself labelled into a mode that needs episodes (never assumed) and validates;
//! - `perturb`: time-warped, jittered copies of the mode's own episodes, kept only when they stay in
//!   the mode and the simulator validates them (without one: only with `keep_unvalidated`, flagged
//!   `validated = false`);
//! - `duplicate`: copies of the mode's own episodes (they add no information);
//! - `reweight`: no new episodes; a sampling weight per episode so the chunk rows drawn per mode
//!   match the target.

use dpdata_modes::episodes::{
    shares_of, EpisodeModes, ModeCount, ModeMethod, ModeModel, DEFAULT_RESAMPLE,
};
use dpdata_modes::kmeans::normalized_entropy;
use dpdata_schemas::chunk::sampler::create_indices;
use dpdata_schemas::chunk::ChunkSpec;
use dpdata_schemas::path_spec::PathSpec;
use dpdata_schemas::{DatasetSpec, Episode};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::json;

use crate::augmentor::{seed_of, Augmentor, Derived};
use crate::config::{BalanceConfig, Generator};
use crate::mirror::Mirror;
use crate::perturb::Perturb;
use crate::validate::Validator;
use crate::{Error, Result};

/// The compiled balance step.
pub struct Balance {
    step: usize,
    config: BalanceConfig,
    mirror: Option<Mirror>,
    perturb: Perturb,
    chunks: ChunkSpec,
}

/// A new episode the step keeps.
#[derive(Debug, Clone)]
pub struct Generated {
    /// The episode it was made from.
    pub parent: usize,
    /// The generator (`mirror`, `perturb`, `duplicate`): the lineage kind.
    pub kind: &'static str,
    /// The episode, params, seed.
    pub derived: Derived,
    /// The simulator's verdict (`None`: not replayed).
    pub validated: Option<bool>,
}

/// What one generator did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GeneratorReport {
    /// The generator.
    pub generator: Generator,
    /// Episodes it made.
    pub tried: usize,
    /// Made episodes labelled into a mode other than the one they were meant for (mirror: into no mode
    /// that needed episodes).
    pub mislabelled: usize,
    /// Made episodes the simulator rejected.
    pub failed: usize,
    /// Made episodes not needed once the modes were full (mirror: one per donor is made).
    pub unused: usize,
    /// Episodes kept.
    pub kept: usize,
    /// Why it kept fewer than needed, when it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// The balance step's record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BalanceReport {
    /// The path and method of the mode model.
    pub model: String,
    /// The mode names.
    pub names: Vec<String>,
    /// Target share per mode.
    pub target: Vec<f64>,
    /// Episode shares per mode before.
    pub before: Vec<f64>,
    /// Episode shares per mode after.
    pub after: Vec<f64>,
    /// Share of the chunk rows a trainer draws per mode after (with the weights, when reweighted).
    pub sampled: Vec<f64>,
    /// `H / log K` of `before`.
    pub entropy_before: f64,
    /// `H / log K` of `after`.
    pub entropy_after: f64,
    /// `H / log K` of `sampled`.
    pub entropy_sampled: f64,
    /// Episodes still missing per mode after every generator.
    pub unmet: Vec<usize>,
    /// The generators, in order.
    pub generators: Vec<GeneratorReport>,
}

/// Everything the step adds.
pub struct BalanceOutcome {
    /// The new episodes, in order.
    pub generated: Vec<Generated>,
    /// A sampling weight per episode (the old ones, then the new), when reweighted.
    pub weights: Option<Vec<f64>>,
    /// The record.
    pub report: BalanceReport,
}

fn step_error(step: usize, key: &str, message: impl Into<String>) -> Error {
    Error::Step {
        step,
        kind: "balance",
        key: key.into(),
        message: message.into(),
    }
}

/// The mutable state the generators share: labels of every episode so far and what each mode needs.
struct Fill<'a> {
    episodes: &'a [Episode],
    labels: Vec<usize>,
    need: Vec<usize>,
    generated: Vec<Generated>,
}

impl Fill<'_> {
    fn episode(&self, index: usize) -> &Episode {
        if index < self.episodes.len() {
            &self.episodes[index]
        } else {
            &self.generated[index - self.episodes.len()].derived.episode
        }
    }

    fn keep(&mut self, mode: usize, generated: Generated) {
        self.need[mode] -= 1;
        self.labels.push(mode);
        self.generated.push(generated);
    }

    /// Keeps the made episodes the simulator did not reject while their mode needs episodes;
    /// `unchecked` is the `validated` flag of an episode no simulator replayed.
    fn keep_valid(
        &mut self,
        report: &mut GeneratorReport,
        made: Vec<(usize, Derived, usize)>,
        verdicts: Vec<Option<bool>>,
        model: &ModeModel,
        unchecked: Option<bool>,
    ) {
        let kind = report.generator.name();
        for ((parent, derived, mode), valid) in made.into_iter().zip(verdicts) {
            if valid == Some(false) {
                report.failed += 1;
                continue;
            }
            if self.need[mode] == 0 {
                report.unused += 1;
                continue;
            }
            report.kept += 1;
            self.keep(
                mode,
                Generated {
                    parent,
                    kind,
                    derived: tag(derived, kind, model, mode),
                    validated: valid.or(unchecked),
                },
            );
        }
    }
}

impl Balance {
    /// Compiles the config of step `step` against the dataset.
    pub fn compile(
        step: usize,
        config: &BalanceConfig,
        spec: &DatasetSpec,
        chunks: &dpdata_schemas::config::ChunkConfig,
    ) -> Result<Balance> {
        let mirror = config
            .mirror
            .as_ref()
            .map(|m| Mirror::compile(step, m, spec))
            .transpose()?;
        Ok(Balance {
            step,
            config: config.clone(),
            mirror,
            perturb: Perturb::compile(step, &config.perturb, spec, chunks)?,
            chunks: ChunkSpec::resolve(chunks, spec)?,
        })
    }

    /// The modes of `episodes`: by the step's rule; else by the model `dpdata modes` saved in the
    /// source dataset (frozen) unless the step sets `path` or `k`; else k-means over `path`, or over
    /// `default_path` (the state dims the actions are relative to).
    pub fn modes(
        &self,
        spec: &DatasetSpec,
        episodes: &[&Episode],
        saved: Option<&EpisodeModes>,
        default_path: Option<PathSpec>,
    ) -> Result<EpisodeModes> {
        let path = match &self.config.path {
            Some(text) => Some(
                text.parse::<PathSpec>()
                    .map_err(|e| step_error(self.step, "path", e))?,
            ),
            None => None,
        };
        let method = match (&self.config.rule, &self.config.k, saved, &path) {
            (Some(rule), ..) => ModeMethod::Rule(rule.clone()),
            (None, None, Some(saved), None) => return Ok(saved.model.label_all(spec, episodes)?),
            (None, k, ..) => ModeMethod::KMeans {
                count: k
                    .as_deref()
                    .unwrap_or("auto")
                    .parse::<ModeCount>()
                    .map_err(|e| step_error(self.step, "k", e))?,
                seed: 0,
            },
        };
        let path = path.or(default_path).ok_or_else(|| {
            step_error(
                self.step,
                "path",
                "the dataset has no 2-D state path: give `path = \"FEATURE:DIMS\"`",
            )
        })?;
        Ok(ModeModel::fit(
            spec,
            episodes,
            &path,
            DEFAULT_RESAMPLE,
            method,
        )?)
    }

    /// Fills the modes of `modes` (the labels of `episodes` by a fitted model).
    pub fn run(
        &self,
        spec: &DatasetSpec,
        episodes: &[Episode],
        modes: &EpisodeModes,
        mut validator: Option<&mut (dyn Validator + '_)>,
        seed: u64,
    ) -> Result<BalanceOutcome> {
        let model = &modes.model;
        let count = model.count();
        let target = if self.config.target.is_empty() {
            vec![1.0 / count as f64; count]
        } else if self.config.target.len() == count {
            self.config.target.clone()
        } else {
            return Err(step_error(
                self.step,
                "target",
                format!(
                    "{} shares for {count} modes ({})",
                    self.config.target.len(),
                    model.names.join(", ")
                ),
            ));
        };
        let labels = modes.labels();
        let before = shares_of(labels.iter().copied(), count);
        let mut fill = Fill {
            episodes,
            need: needs(&labels, &target),
            labels,
            generated: Vec::new(),
        };
        let mut reports = Vec::new();
        let mut weights = None;
        for generator in &self.config.generators {
            let report = match generator {
                Generator::Mirror => {
                    self.mirror_into(spec, model, &mut fill, validator.as_deref_mut(), seed)?
                }
                Generator::Perturb => {
                    self.perturb_into(spec, model, &mut fill, validator.as_deref_mut(), seed)?
                }
                Generator::Duplicate => duplicate_into(&mut fill),
                Generator::Reweight => {
                    let lengths: Vec<usize> = (0..fill.labels.len())
                        .map(|i| fill.episode(i).length)
                        .collect();
                    weights = Some(self.weights(&lengths, &fill.labels, &target));
                    empty(Generator::Reweight)
                }
            };
            reports.push(report);
        }
        let lengths: Vec<usize> = (0..fill.labels.len())
            .map(|i| fill.episode(i).length)
            .collect();
        let rows: Vec<f64> = lengths.iter().map(|l| self.rows_of(*l) as f64).collect();
        let mut sampled = vec![0.0; count];
        for (i, mode) in fill.labels.iter().enumerate() {
            sampled[*mode] += rows[i] * weights.as_ref().map_or(1.0, |w: &Vec<f64>| w[i]);
        }
        let total: f64 = sampled.iter().sum();
        sampled
            .iter_mut()
            .for_each(|s| *s /= total.max(f64::MIN_POSITIVE));
        let after = shares_of(fill.labels.iter().copied(), count);
        let report = BalanceReport {
            model: describe(model),
            names: model.names.clone(),
            entropy_before: normalized_entropy(&before),
            entropy_after: normalized_entropy(&after),
            entropy_sampled: normalized_entropy(&sampled),
            target,
            before,
            after,
            sampled,
            unmet: fill.need.clone(),
            generators: reports,
        };
        Ok(BalanceOutcome {
            generated: fill.generated,
            weights,
            report,
        })
    }

    /// Chunk rows an episode of `length` frames gives.
    fn rows_of(&self, length: usize) -> usize {
        create_indices(
            &[length],
            self.chunks.pred_horizon,
            self.chunks.pad_before,
            self.chunks.pad_after,
        )
        .len()
    }

    /// Episode weights so each mode's rows get its target share of the draws (over the modes that
    /// have rows), the mean row weight 1.
    fn weights(&self, lengths: &[usize], labels: &[usize], target: &[f64]) -> Vec<f64> {
        let rows: Vec<usize> = lengths.iter().map(|l| self.rows_of(*l)).collect();
        let mut per_mode = vec![0usize; target.len()];
        for (r, m) in rows.iter().zip(labels) {
            per_mode[*m] += r;
        }
        let total: usize = per_mode.iter().sum();
        let present: f64 = target
            .iter()
            .zip(&per_mode)
            .filter(|(_, r)| **r > 0)
            .map(|(t, _)| t)
            .sum();
        labels
            .iter()
            .map(|m| {
                if per_mode[*m] == 0 || present <= 0.0 {
                    0.0
                } else {
                    target[*m] / present * total as f64 / per_mode[*m] as f64
                }
            })
            .collect()
    }

    fn mirror_into(
        &self,
        spec: &DatasetSpec,
        model: &ModeModel,
        fill: &mut Fill,
        validator: Option<&mut (dyn Validator + '_)>,
        seed: u64,
    ) -> Result<GeneratorReport> {
        let mut report = empty(Generator::Mirror);
        let Some(mirror) = &self.mirror else {
            return Ok(report);
        };
        // Donors: episodes of the modes that need nothing, in a seeded order.
        let mut donors: Vec<usize> = (0..fill.labels.len())
            .filter(|i| fill.need[fill.labels[*i]] == 0)
            .collect();
        if fill.need.iter().all(|n| *n == 0) || donors.is_empty() {
            return Ok(report);
        }
        dpdata_core::rng::Rng::new(seed_of(&[seed, self.step as u64, 0])).shuffle(&mut donors);
        let made: Vec<(usize, Derived, usize)> = donors
            .par_iter()
            .map(|&parent| {
                let episode = fill.episode(parent);
                let derived = mirror
                    .derive(
                        episode,
                        parent,
                        seed_of(&[seed, self.step as u64, parent as u64]),
                    )?
                    .into_iter()
                    .next()
                    .ok_or_else(|| step_error(self.step, "mirror", "the mirror made no episode"))?;
                let (mode, _) = model.label(spec, &derived.episode)?;
                Ok((parent, derived, mode))
            })
            .collect::<Result<_>>()?;
        report.tried = made.len();
        // Only as many as the modes need, in donor order; validated in one batch.
        let mut wanted = fill.need.clone();
        let mut landing = Vec::new();
        for (parent, derived, mode) in made {
            if wanted[mode] == 0 {
                if fill.need[mode] == 0 {
                    report.mislabelled += 1;
                } else {
                    report.unused += 1;
                }
                continue;
            }
            wanted[mode] -= 1;
            landing.push((parent, derived, mode));
        }
        let verdicts = verdicts(validator, &landing)?;
        fill.keep_valid(&mut report, landing, verdicts, model, None);
        Ok(report)
    }

    fn perturb_into(
        &self,
        spec: &DatasetSpec,
        model: &ModeModel,
        fill: &mut Fill,
        mut validator: Option<&mut (dyn Validator + '_)>,
        seed: u64,
    ) -> Result<GeneratorReport> {
        let mut report = empty(Generator::Perturb);
        if validator.is_none() && !self.config.keep_unvalidated {
            if fill.need.iter().any(|n| *n > 0) {
                report.note = Some("no simulator: give --validate, or keep_unvalidated = true to keep perturbed episodes flagged validated = false".into());
            }
            return Ok(report);
        }
        for mode in 0..fill.need.len() {
            let sources: Vec<usize> = (0..fill.episodes.len())
                .filter(|i| fill.labels[*i] == mode)
                .collect();
            if fill.need[mode] > 0 && sources.is_empty() {
                report.note = Some(format!(
                    "mode {} has no episode of its own to perturb",
                    model.names[mode]
                ));
                continue;
            }
            let budget = fill.need[mode] * self.config.tries;
            let mut attempt = 0;
            while fill.need[mode] > 0 && attempt < budget {
                let round: Vec<(usize, usize)> = (attempt..(attempt + fill.need[mode]).min(budget))
                    .map(|a| (a, sources[a % sources.len()]))
                    .collect();
                attempt += round.len();
                let made: Vec<(usize, Derived, usize)> = round
                    .par_iter()
                    .map(|&(a, parent)| {
                        let draw = seed_of(&[seed, self.step as u64, 1, mode as u64, a as u64]);
                        let (episode, speed, jitter) =
                            self.perturb.perturb(fill.episode(parent), draw);
                        let (label, _) = model.label(spec, &episode)?;
                        let derived = Derived {
                            episode,
                            params: json!({ "speed": speed, "jitter": jitter, "attempt": a }),
                            seed: Some(draw),
                            measures: Default::default(),
                        };
                        Ok((parent, derived, label))
                    })
                    .collect::<Result<_>>()?;
                report.tried += made.len();
                let staying: Vec<(usize, Derived, usize)> = made
                    .into_iter()
                    .filter(|(_, _, label)| *label == mode)
                    .collect();
                report.mislabelled += round.len() - staying.len();
                let verdicts = verdicts(validator.as_deref_mut(), &staying)?;
                // Without a simulator nothing vouches for a perturbation.
                fill.keep_valid(&mut report, staying, verdicts, model, Some(false));
            }
            if fill.need[mode] > 0 {
                report.note = Some(format!(
                    "mode {}: {} still missing after {budget} tries",
                    model.names[mode], fill.need[mode]
                ));
            }
        }
        Ok(report)
    }
}

/// Copies of each needy mode's own episodes, round robin.
fn duplicate_into(fill: &mut Fill) -> GeneratorReport {
    let mut report = empty(Generator::Duplicate);
    for mode in 0..fill.need.len() {
        let sources: Vec<usize> = (0..fill.episodes.len())
            .filter(|i| fill.labels[*i] == mode)
            .collect();
        let mut next = 0;
        while fill.need[mode] > 0 && !sources.is_empty() {
            let parent = sources[next % sources.len()];
            next += 1;
            report.tried += 1;
            report.kept += 1;
            let episode = fill.episode(parent).clone();
            fill.keep(
                mode,
                Generated {
                    parent,
                    kind: "duplicate",
                    derived: Derived {
                        episode,
                        params: json!({ "balance_mode": mode, "adds_information": false }),
                        seed: None,
                        measures: Default::default(),
                    },
                    validated: None,
                },
            );
        }
    }
    report
}

/// Episodes each mode lacks for `target`: the set grows until the most over-represented mode
/// (relative to its target) is at its share.
fn needs(labels: &[usize], target: &[f64]) -> Vec<usize> {
    let mut counts = vec![0usize; target.len()];
    for l in labels {
        counts[*l] += 1;
    }
    let total = counts
        .iter()
        .zip(target)
        .filter(|(_, t)| **t > 0.0)
        .map(|(c, t)| (*c as f64 / t).ceil())
        .fold(labels.len() as f64, f64::max);
    counts
        .iter()
        .zip(target)
        .map(|(c, t)| ((t * total).round() as usize).saturating_sub(*c))
        .collect()
}

fn empty(generator: Generator) -> GeneratorReport {
    GeneratorReport {
        generator,
        tried: 0,
        mislabelled: 0,
        failed: 0,
        unused: 0,
        kept: 0,
        note: None,
    }
}

/// Records the balance in a new episode's params.
fn tag(mut derived: Derived, generator: &str, model: &ModeModel, mode: usize) -> Derived {
    if let Some(object) = derived.params.as_object_mut() {
        object.insert(
            "balance".into(),
            json!({ "generator": generator, "mode": mode, "mode_name": model.names[mode] }),
        );
    }
    derived
}

fn verdicts(
    validator: Option<&mut (dyn Validator + '_)>,
    made: &[(usize, Derived, usize)],
) -> Result<Vec<Option<bool>>> {
    let Some(validator) = validator else {
        return Ok(vec![None; made.len()]);
    };
    let mut out = Vec::with_capacity(made.len());
    for batch in made.chunks(64) {
        let episodes: Vec<&Episode> = batch.iter().map(|(_, d, _)| &d.episode).collect();
        out.extend(
            validator
                .check(&episodes)?
                .into_iter()
                .map(|v| Some(v.valid)),
        );
    }
    Ok(out)
}

fn describe(model: &ModeModel) -> String {
    match &model.method {
        ModeMethod::KMeans { .. } => format!("k-means over {}", model.path),
        ModeMethod::Rule(rule) => {
            format!("rule on {} dim {}", rule.feature, rule.dim)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn needs_fill_every_mode_up_to_the_largest_relative_to_its_target() {
        let labels: Vec<usize> = [vec![0; 36], vec![1; 4]].concat();
        assert_eq!(needs(&labels, &[0.5, 0.5]), vec![0, 32]);
        assert_eq!(needs(&labels, &[0.6, 0.4]), vec![0, 20]);
        assert_eq!(needs(&labels, &[0.9, 0.1]), vec![0, 0]);
        assert_eq!(needs(&[0, 1, 2], &[1.0 / 3.0; 3]), vec![0, 0, 0]);
        assert_eq!(needs(&[0, 0, 0, 0], &[0.5, 0.5]), vec![0, 4]);
    }
}
