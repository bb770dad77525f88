//! What the network learns: DDPM noise prediction, or CIDM's time-invariant clipped denoising field
//! with central sampling and the radial L1 loss.

use candle_core::{Device, Tensor};
use dpdata_schemas::rng::Rng;
use serde::{Deserialize, Serialize};

use crate::schedule::NoiseSchedule;
use crate::Result;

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

/// One batch of network inputs and targets.
#[derive(Debug)]
pub struct Batch {
    /// The noisy chunks `(B, T, D)`.
    pub sample: Tensor,
    /// The diffusion step of each row (0 for CIDM).
    pub timesteps: Vec<f32>,
    /// The stacked observations `(B, G)`.
    pub cond: Tensor,
    /// What the network should output `(B, T, D)`.
    pub target: Tensor,
    /// CIDM's per-row radial weight `(B, 1, 1)`.
    pub weight: Option<Tensor>,
}

/// Draws a standard normal f32.
pub fn normal(rng: &mut Rng) -> f32 {
    rng.normal() as f32
}

impl Objective {
    /// Builds the batch for clean chunks `actions` (`rows x T*D`, normalized) under `obs`
    /// (`rows x G`), drawing noise from `rng`.
    #[allow(clippy::too_many_arguments)]
    pub fn batch(
        &self,
        schedule: &NoiseSchedule,
        obs: &[f32],
        actions: &[f32],
        rows: usize,
        horizon: usize,
        action_dim: usize,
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
        let device = Device::Cpu;
        let shape = (rows, horizon, action_dim);
        let weight = if weights.is_empty() {
            None
        } else {
            Some(Tensor::from_vec(weights, (rows, 1, 1), &device)?)
        };
        Ok(Batch {
            sample: Tensor::from_vec(sample, shape, &device)?,
            timesteps,
            cond: Tensor::from_slice(obs, (rows, obs.len() / rows), &device)?,
            target: Tensor::from_vec(target, shape, &device)?,
            weight,
        })
    }

    /// The scalar loss of `prediction` against the batch: MSE for DDPM, radial-weighted L1 for CIDM.
    pub fn loss(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        let error = (prediction - &batch.target)?;
        Ok(match &batch.weight {
            None => error.sqr()?.mean_all()?,
            Some(weight) => error.abs()?.broadcast_mul(weight)?.mean_all()?,
        })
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
            .batch(&schedule, &obs, &actions, 64, 4, 2, &mut Rng::new(3))
            .expect("batch");
        let sample = batch
            .sample
            .reshape((64, ()))
            .expect("flat")
            .to_vec2::<f32>()
            .expect("v");
        let target = batch
            .target
            .reshape((64, ()))
            .expect("flat")
            .to_vec2::<f32>()
            .expect("v");
        let weight = batch
            .weight
            .expect("weights")
            .flatten_all()
            .expect("f")
            .to_vec1::<f32>()
            .expect("v");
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
            for (o, t) in offset.iter().zip(&target[r]) {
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
            .batch(&schedule, &[0.0; 4], &actions, 4, 4, 2, &mut Rng::new(1))
            .expect("batch");
        let sample = batch
            .sample
            .reshape((4, ()))
            .expect("f")
            .to_vec2::<f32>()
            .expect("v");
        let noise = batch
            .target
            .reshape((4, ()))
            .expect("f")
            .to_vec2::<f32>()
            .expect("v");
        for r in 0..4 {
            let ab = schedule.alphas_cumprod[batch.timesteps[r] as usize];
            for k in 0..8 {
                let expected = ab.sqrt() * 0.5 + (1.0 - ab).sqrt() * f64::from(noise[r][k]);
                assert!((f64::from(sample[r][k]) - expected).abs() < 1e-5);
            }
        }
        assert!(batch.weight.is_none());
    }
}
