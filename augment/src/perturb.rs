//! `kind = "perturb"`: copies of an episode replayed at another speed from a moved start.
//!
//! Time-warp: at speed `s` the copy has `round((L - 1) / s) + 1` frames and frame `j` is the source at
//! time `j s` (vectors interpolated linearly between the two frames around it, images and the task
//! from the nearest frame). Jitter: the same offset `a (1 + cos(pi t)) / 2` (`t` from 0 at the first
//! frame to 1 at the last, `a` drawn uniformly in `[-jitter, jitter]` per dim) is added to every
//! `points` group, so a state and its absolute target move together: the episode starts up to
//! `jitter` away and converges smoothly on its own last frame (the goal stays where it was).
//! Neither is physics: the simulator decides whether a perturbed episode is kept.

use dpdata_core::rng::Rng;
use dpdata_schemas::config::ChunkConfig;
use dpdata_schemas::{Column, DatasetSpec, Episode};
use serde_json::json;

use crate::augmentor::{seed_of, Augmentor, Derived, Measures};
use crate::config::{DimsRef, PerturbConfig};
use crate::{Error, Result};

/// The compiled perturbation.
#[derive(Debug, Clone)]
pub struct Perturb {
    copies: usize,
    speed: [f64; 2],
    jitter: f64,
    /// Feature index and dims of each group the offset moves.
    groups: Vec<(usize, Vec<usize>)>,
}

fn step_error(step: usize, key: &str, message: impl Into<String>) -> Error {
    Error::Step {
        step,
        kind: "perturb",
        key: key.into(),
        message: message.into(),
    }
}

/// The default groups: the state dims the actions are relative to, and the action dims.
fn default_points(spec: &DatasetSpec, chunks: &ChunkConfig) -> Vec<DimsRef> {
    let width = spec
        .feature_index(&chunks.action_feature)
        .and_then(|i| spec.features[i].vector_dim())
        .unwrap_or(0);
    let action = chunks
        .action_dims
        .clone()
        .unwrap_or_else(|| (0..width).collect());
    let state = chunks.state_dims.clone().unwrap_or_else(|| action.clone());
    vec![
        DimsRef {
            feature: chunks.relative_to.clone(),
            dims: state,
        },
        DimsRef {
            feature: chunks.action_feature.clone(),
            dims: action,
        },
    ]
}

impl Perturb {
    /// Compiles the config of step `step` against the dataset.
    pub fn compile(
        step: usize,
        config: &PerturbConfig,
        spec: &DatasetSpec,
        chunks: &ChunkConfig,
    ) -> Result<Perturb> {
        config
            .check()
            .map_err(|out| step_error(step, out.key, out.message))?;
        let points = if config.points.is_empty() {
            default_points(spec, chunks)
        } else {
            config.points.clone()
        };
        let mut groups = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            let key = format!("points[{i}]");
            let index = spec.feature_index(&p.feature).ok_or_else(|| {
                step_error(
                    step,
                    &key,
                    format!("the dataset has no feature `{}`", p.feature),
                )
            })?;
            let width = spec.features[index].vector_dim().ok_or_else(|| {
                step_error(
                    step,
                    &key,
                    format!("`{}` is an image, not a vector", p.feature),
                )
            })?;
            if let Some(d) = p.dims.iter().find(|d| **d >= width) {
                return Err(step_error(
                    step,
                    &key,
                    format!("dim {d} is out of range: `{}` has {width} dims", p.feature),
                ));
            }
            groups.push((index, p.dims.clone()));
        }
        if let Some((_, first)) = groups.first() {
            if groups.iter().any(|(_, dims)| dims.len() != first.len()) {
                return Err(step_error(
                    step,
                    "points",
                    "every group takes the same offset, so each needs as many dims",
                ));
            }
        }
        Ok(Perturb {
            copies: config.copies,
            speed: config.speed,
            jitter: config.jitter,
            groups,
        })
    }

    /// One perturbed copy of `parent` drawn from `seed`, with its speed and start offsets.
    pub fn perturb(&self, parent: &Episode, seed: u64) -> (Episode, f64, Vec<f64>) {
        let mut rng = Rng::new(seed);
        let speed = rng.range(self.speed[0], self.speed[1]);
        let width = self.groups.first().map_or(0, |(_, dims)| dims.len());
        let amplitude: Vec<f64> = (0..width)
            .map(|_| rng.range(-self.jitter, self.jitter))
            .collect();
        let last = parent.length.saturating_sub(1);
        let length = if parent.length < 2 {
            parent.length
        } else {
            ((last as f64 / speed).round() as usize + 1).max(2)
        };
        let times: Vec<f64> = (0..length)
            .map(|j| (j as f64 * speed).min(last as f64))
            .collect();
        let mut columns: Vec<Column> = parent
            .columns
            .iter()
            .map(|column| match column {
                Column::Vector(values) => {
                    let dim = values.len() / parent.length.max(1);
                    Column::Vector(resample(values, dim, &times))
                }
                Column::Image(frames) => Column::Image(
                    times
                        .iter()
                        .map(|t| frames[(t.round() as usize).min(last)].clone())
                        .collect(),
                ),
            })
            .collect();
        for (index, dims) in &self.groups {
            let Some(Column::Vector(values)) = columns.get_mut(*index) else {
                continue;
            };
            let dim = values.len() / length.max(1);
            for (j, row) in values.chunks_exact_mut(dim.max(1)).enumerate() {
                let t = j as f64 / (length - 1).max(1) as f64;
                let taper = 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
                for (d, a) in dims.iter().zip(&amplitude) {
                    row[*d] = (f64::from(row[*d]) + a * taper) as f32;
                }
            }
        }
        let episode = Episode {
            task: parent.task.clone(),
            length,
            columns,
            origin: parent.origin.clone(),
        };
        (episode, speed, amplitude)
    }
}

/// Rows of `dim` values sampled at fractional frame `times` (linear between neighbours).
fn resample(values: &[f32], dim: usize, times: &[f64]) -> Vec<f32> {
    let frames = values.len() / dim.max(1);
    let mut out = Vec::with_capacity(times.len() * dim);
    for t in times {
        let lo = (t.floor() as usize).min(frames.saturating_sub(1));
        let hi = (lo + 1).min(frames.saturating_sub(1));
        let f = t - lo as f64;
        for d in 0..dim {
            let (a, b) = (
                f64::from(values[lo * dim + d]),
                f64::from(values[hi * dim + d]),
            );
            out.push((a + (b - a) * f) as f32);
        }
    }
    out
}

impl Augmentor for Perturb {
    fn kind(&self) -> &'static str {
        "perturb"
    }

    fn derive(&self, parent: &Episode, _parent_index: usize, seed: u64) -> Result<Vec<Derived>> {
        Ok((0..self.copies)
            .map(|copy| {
                let seed = seed_of(&[seed, copy as u64]);
                let (episode, speed, amplitude) = self.perturb(parent, seed);
                Derived {
                    episode,
                    params: json!({ "copy": copy, "speed": speed, "jitter": amplitude }),
                    seed: Some(seed),
                    measures: Measures::default(),
                }
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpdata_schemas::{EpisodeOrigin, FeatureSpec};

    fn spec() -> DatasetSpec {
        DatasetSpec::new(
            10,
            vec![
                FeatureSpec::vector("observation.state", 2, None),
                FeatureSpec::vector("action", 2, None),
                FeatureSpec::image("observation.image", 4, 4, 3),
            ],
        )
    }

    fn chunks() -> ChunkConfig {
        ChunkConfig::default()
    }

    fn line(length: usize) -> Episode {
        let states: Vec<f32> = (0..length).flat_map(|i| [i as f32, 0.0]).collect();
        Episode {
            task: "t".into(),
            length,
            columns: vec![
                Column::Vector(states.clone()),
                Column::Vector(states),
                Column::Image((0..length).map(|i| vec![i as u8]).collect()),
            ],
            origin: EpisodeOrigin {
                input: 0,
                source_episode: 0,
                from_frame: 0,
                to_frame: length,
            },
        }
    }

    #[test]
    fn time_warp_resamples_the_grid_and_the_offset_moves_the_start_only() {
        let config = PerturbConfig {
            speed: [1.25, 1.25],
            jitter: 0.5,
            ..PerturbConfig::default()
        };
        let perturb = Perturb::compile(0, &config, &spec(), &chunks()).expect("compile");
        let (episode, speed, amplitude) = perturb.perturb(&line(21), 7);
        assert_eq!(speed, 1.25);
        assert_eq!(episode.length, 17, "round(20 / 1.25) + 1");
        let Column::Vector(states) = &episode.columns[0] else {
            panic!("vector");
        };
        let Column::Vector(actions) = &episode.columns[1] else {
            panic!("vector");
        };
        assert_eq!(states, actions, "state and target move together");
        assert!((f64::from(states[0]) - amplitude[0]).abs() < 1e-6);
        assert!((f64::from(states[1]) - amplitude[1]).abs() < 1e-6);
        assert!((states[32] - 20.0).abs() < 1e-5 && states[33].abs() < 1e-5);
        // Frame 8 samples time 10, halfway: half the offset.
        assert!((f64::from(states[16]) - (10.0 + amplitude[0] / 2.0)).abs() < 1e-5);
        assert!((f64::from(states[17]) - amplitude[1] / 2.0).abs() < 1e-5);
        assert!(amplitude.iter().all(|a| a.abs() <= 0.5));
        let Column::Image(frames) = &episode.columns[2] else {
            panic!("image");
        };
        assert_eq!(frames[8], vec![10], "the nearest frame's image");
        assert_eq!(perturb.perturb(&line(21), 7), perturb.perturb(&line(21), 7));
        assert_ne!(
            perturb.perturb(&line(21), 7).2,
            perturb.perturb(&line(21), 8).2
        );
    }

    #[test]
    fn groups_are_checked_against_the_dataset() {
        let config = PerturbConfig {
            points: vec![DimsRef {
                feature: "observation.state".into(),
                dims: vec![2],
            }],
            ..PerturbConfig::default()
        };
        let err = Perturb::compile(1, &config, &spec(), &chunks()).expect_err("dim 2");
        assert!(err.to_string().contains("dim 2 is out of range"), "{err}");
        let config = PerturbConfig {
            speed: [1.2, 0.8],
            ..PerturbConfig::default()
        };
        let err = Perturb::compile(1, &config, &spec(), &chunks()).expect_err("speed");
        assert!(err.to_string().contains("speed"), "{err}");
    }
}
