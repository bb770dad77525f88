//! What the network learns: DDPM noise prediction, or CIDM's time-invariant clipped denoising field
//! with central sampling and the radial L1 loss.

use dpdata_core::rng::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::training::schedule::NoiseSchedule;

/// The training objective.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Objective {
    /// DDPM: predict the noise added at a random step of the cosine schedule (MSE).
    Ddpm,
    /// CIDM: predict `y - y*` inside radius `radius` of the demonstrated chunk `y*`, a vector of length
    /// `radius` pointing away from it outside; the network sees no timestep.
    Cidm {
        /// The clipping radius c, in normalized action units (over the whole chunk).
        radius: f64,
    },
}

/// The largest weight of CIDM's radial loss, `min(1 / sqrt(r), 10)`.
pub const CIDM_MAX_WEIGHT: f64 = 10.0;

/// One batch of network inputs and targets, row-major.
#[derive(Debug)]
pub struct Batch {
    /// The noisy chunks `(B, T, D)`.
    pub sample: Vec<f32>,
    /// The diffusion step of each row (0 for CIDM).
    pub timesteps: Vec<f32>,
    /// The stacked observations `(B, G)`.
    pub cond: Vec<f32>,
    /// What the network should output `(B, T, D)`.
    pub target: Vec<f32>,
    /// CIDM's radial weight of each row.
    pub weight: Option<Vec<f32>>,
}

/// Draws a standard normal f32.
pub fn normal(rng: &mut Rng) -> f32 {
    rng.normal() as f32
}

impl Objective {
    /// Builds the batch for clean chunks `actions` (`rows x T*D`, normalized, with `(rows, T, D)`
    /// as `shape`) under `obs` (`rows x G`), drawing noise from `rng`.
    pub fn batch(
        &self,
        schedule: &NoiseSchedule,
        (obs, actions): (&[f32], &[f32]),
        (rows, horizon, action_dim): (usize, usize, usize),
        rng: &mut Rng,
    ) -> Result<Batch> {
        let width = horizon * action_dim;
        let mut sample = actions.to_vec();
        let mut target = vec![0f32; actions.len()];
        let mut timesteps = vec![0f32; rows];
        let mut weights = Vec::new();
        match *self {
            Objective::Ddpm => {
                for r in 0..rows {
                    let t = (rng.next_u64() % schedule.len() as u64) as usize;
                    timesteps[r] = t as f32;
                    let noise = &mut target[r * width..(r + 1) * width];
                    noise.iter_mut().for_each(|e| *e = normal(rng));
                    schedule.add_noise(&mut sample[r * width..(r + 1) * width], noise, t);
                }
            }
            Objective::Cidm { radius } => {
                // Central sampling: a point on the segment from the demonstrated chunk y* to a uniform
                // draw u over the normalized action box (where inference starts), at y* + s (u - y*)
                // with s = v^2 (v uniform), so training points are dense near y* and still cover
                // every point the iteration passes through on its way from the start.
                for r in 0..rows {
                    let row = r * width..(r + 1) * width;
                    let s = rng.uniform().powi(2);
                    let offset: Vec<f64> = actions[row.clone()]
                        .iter()
                        .map(|a| s * (rng.range(-1.0, 1.0) - f64::from(*a)))
                        .collect();
                    let distance = offset.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-6);
                    let clip = if distance < radius {
                        1.0
                    } else {
                        radius / distance
                    };
                    for (k, o) in row.zip(&offset) {
                        sample[k] = (f64::from(actions[k]) + o) as f32;
                        target[k] = (o * clip) as f32;
                    }
                    weights.push((1.0 / distance.sqrt()).min(CIDM_MAX_WEIGHT) as f32);
                }
            }
        }
        Ok(Batch {
            sample,
            timesteps,
            cond: obs.to_vec(),
            target,
            weight: (!weights.is_empty()).then_some(weights),
        })
    }

    /// The loss of `prediction` against the batch (MSE for DDPM, radial-weighted L1 for CIDM, both
    /// a mean over every value) and its gradient with respect to `prediction`.
    pub fn loss_grad(&self, prediction: &[f32], batch: &Batch) -> Result<(f64, Vec<f32>)> {
        if prediction.len() != batch.target.len() {
            return Err(Error::Shape {
                what: "loss".into(),
                unit: "prediction",
                got: prediction.len(),
                expected: batch.target.len(),
            });
        }
        let n = prediction.len().max(1) as f64;
        let width = prediction.len() / batch.timesteps.len().max(1);
        let mut total = 0.0f64;
        let grad: Vec<f32> = prediction
            .iter()
            .zip(&batch.target)
            .enumerate()
            .map(|(i, (p, t))| {
                let error = f64::from(p - t);
                match &batch.weight {
                    None => {
                        total += error * error;
                        (2.0 * error / n) as f32
                    }
                    Some(weights) => {
                        let w = f64::from(weights[i / width]);
                        total += w * error.abs();
                        // torch's abs has gradient 0 at 0.
                        let sign = if error > 0.0 {
                            1.0
                        } else if error < 0.0 {
                            -1.0
                        } else {
                            0.0
                        };
                        (w * sign / n) as f32
                    }
                }
            })
            .collect();
        Ok((total / n, grad))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cidm_targets_are_clipped_and_point_away_from_the_demo() {
        let schedule = NoiseSchedule::squaredcos_cap_v2(100);
        let actions = vec![0.25f32; 64 * 8];
        let obs = vec![0f32; 64 * 3];
        let objective = Objective::Cidm { radius: 0.5 };
        let batch = objective
            .batch(&schedule, (&obs, &actions), (64, 4, 2), &mut Rng::new(3))
            .expect("batch");
        let sample: Vec<&[f32]> = batch.sample.chunks(8).collect();
        let target: Vec<&[f32]> = batch.target.chunks(8).collect();
        let weight = batch.weight.clone().expect("weights");
        let mut inside = 0;
        for r in 0..64 {
            let offset: Vec<f64> = sample[r].iter().map(|v| f64::from(*v) - 0.25).collect();
            let distance = offset.iter().map(|v| v * v).sum::<f64>().sqrt();
            let norm = target[r]
                .iter()
                .map(|v| f64::from(*v).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!((norm - distance.min(0.5)).abs() < 1e-4, "row {r}");
            for (o, t) in offset.iter().zip(target[r].iter()) {
                assert!((o / distance - f64::from(*t) / norm).abs() < 1e-3);
            }
            let expected = (1.0 / distance.sqrt()).min(10.0);
            assert!((f64::from(weight[r]) - expected).abs() < 1e-3 * expected);
            inside += usize::from(distance < 0.5);
        }
        // |u - y*| is about 1.2 over 8 dims, so s = v^2 < 0.4 (v < 0.63) lands inside: ~60%.
        assert!(
            (20..=56).contains(&inside),
            "{inside} of 64 inside the radius"
        );
    }

    #[test]
    fn ddpm_targets_are_the_added_noise() {
        let schedule = NoiseSchedule::squaredcos_cap_v2(100);
        let actions = vec![0.5f32; 4 * 8];
        let batch = Objective::Ddpm
            .batch(
                &schedule,
                (&[0.0; 4], &actions),
                (4, 4, 2),
                &mut Rng::new(1),
            )
            .expect("batch");
        let sample: Vec<&[f32]> = batch.sample.chunks(8).collect();
        let noise: Vec<&[f32]> = batch.target.chunks(8).collect();
        for r in 0..4 {
            let ab = schedule.alphas_cumprod[batch.timesteps[r] as usize];
            for k in 0..8 {
                let expected = ab.sqrt() * 0.5 + (1.0 - ab).sqrt() * f64::from(noise[r][k]);
                assert!((f64::from(sample[r][k]) - expected).abs() < 1e-5);
            }
        }
        assert!(batch.weight.is_none());
    }

    /// Both losses and their gradients against central differences.
    #[test]
    fn loss_gradients_match_finite_differences() {
        let schedule = NoiseSchedule::squaredcos_cap_v2(100);
        let actions: Vec<f32> = (0..3 * 8).map(|i| (i as f32 * 0.37).sin()).collect();
        for objective in [Objective::Ddpm, Objective::Cidm { radius: 0.5 }] {
            let batch = objective
                .batch(
                    &schedule,
                    (&[0.0; 6], &actions),
                    (3, 4, 2),
                    &mut Rng::new(9),
                )
                .expect("batch");
            let prediction: Vec<f32> = (0..24).map(|i| (i as f32 * 0.11).cos()).collect();
            let (loss, grad) = objective.loss_grad(&prediction, &batch).expect("loss");
            for i in [0, 7, 13, 23] {
                let h = 1e-3f32;
                let (mut up, mut down) = (prediction.clone(), prediction.clone());
                up[i] += h;
                down[i] -= h;
                let numeric = (objective.loss_grad(&up, &batch).expect("up").0
                    - objective.loss_grad(&down, &batch).expect("down").0)
                    / f64::from(2.0 * h);
                assert!(
                    (numeric - f64::from(grad[i])).abs() < 1e-3,
                    "{objective:?} [{i}]: {numeric} vs {}",
                    grad[i]
                );
            }
            assert!(loss > 0.0);
        }
    }
}
