//! AdamW (decoupled weight decay, as torch) fused with the EMA update into one in-place pass over
//! the flat parameter vector, and diffusion_policy's learning-rate schedule (linear warmup, then cosine).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// AdamW settings (diffusion_policy's CNN defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    /// Peak learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        AdamWConfig {
            lr: 1e-4,
            beta1: 0.95,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-6,
        }
    }
}

/// The learning-rate factor at `step`: `step / warmup` during warmup, then
/// `0.5 (1 + cos(pi (step - warmup) / (total - warmup)))` (diffusers' `cosine`; factor 0 at step 0).
pub fn lr_factor(step: usize, warmup: usize, total: usize) -> f64 {
    if step < warmup {
        return step as f64 / warmup.max(1) as f64;
    }
    let progress = (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64;
    0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
}

/// diffusion_policy's EMA decay after `updates` previous updates: 0 for the first two, then
/// `clamp(1 - (1 + s)^-0.75, 0, 0.9999)` with `s = updates - 1`.
pub fn ema_decay(updates: usize) -> f64 {
    let s = updates.saturating_sub(1) as f64;
    if s <= 0.0 {
        return 0.0;
    }
    (1.0 - (1.0 + s).powf(-0.75)).clamp(0.0, 0.9999)
}

/// Values per parallel update task.
const GRAIN: usize = 1 << 14;

/// AdamW over a model's flat parameter vector, with its moments and EMA weights (same layout).
#[derive(Debug, Clone)]
pub struct AdamW {
    config: AdamWConfig,
    /// The raw (trained) weights.
    pub params: Vec<f32>,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
    /// Exponential moving average of the weights.
    pub ema: Vec<f32>,
    /// Optimizer steps taken.
    pub step: usize,
}

impl AdamW {
    /// Fresh moments; the EMA starts as a copy of the weights.
    pub fn new(config: AdamWConfig, params: Vec<f32>) -> AdamW {
        let n = params.len();
        AdamW {
            config,
            ema: params.clone(),
            params,
            m: vec![0.0; n],
            v: vec![0.0; n],
            step: 0,
        }
    }

    /// One update with learning rate `lr` from `grads` (the parameters' layout), then the EMA
    /// update, in place (element-wise, so the result does not depend on the thread count).
    pub fn step(&mut self, grads: &[f32], lr: f64) -> Result<()> {
        if grads.len() != self.params.len() {
            return Err(Error::Shape {
                what: "AdamW".into(),
                unit: "gradient",
                got: grads.len(),
                expected: self.params.len(),
            });
        }
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        let u = Update {
            lr,
            beta1: c.beta1,
            beta2: c.beta2,
            eps: c.eps,
            decay: 1.0 - lr * c.weight_decay,
            correction1: 1.0 - c.beta1.powi(t),
            correction2_sqrt: (1.0 - c.beta2.powi(t)).sqrt(),
            ema: ema_decay(self.step - 1),
        };
        self.params
            .par_chunks_mut(GRAIN)
            .zip(self.m.par_chunks_mut(GRAIN))
            .zip(self.v.par_chunks_mut(GRAIN))
            .zip(self.ema.par_chunks_mut(GRAIN))
            .zip(grads.par_chunks(GRAIN))
            .for_each(|((((p, m), v), e), g)| u.apply(p, m, v, e, g));
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Update {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    decay: f64,
    correction1: f64,
    correction2_sqrt: f64,
    ema: f64,
}

impl Update {
    fn apply(
        &self,
        params: &mut [f32],
        m: &mut [f32],
        v: &mut [f32],
        ema: &mut [f32],
        grads: &[f32],
    ) {
        let step_size = self.lr / self.correction1;
        for ((((p, g), m), v), e) in params
            .iter_mut()
            .zip(grads)
            .zip(m.iter_mut())
            .zip(v.iter_mut())
            .zip(ema.iter_mut())
        {
            let g = f64::from(*g);
            let mut pv = f64::from(*p) * self.decay;
            let mv = self.beta1 * f64::from(*m) + (1.0 - self.beta1) * g;
            let vv = self.beta2 * f64::from(*v) + (1.0 - self.beta2) * g * g;
            pv -= step_size * mv / (vv.sqrt() / self.correction2_sqrt + self.eps);
            *m = mv as f32;
            *v = vv as f32;
            *p = pv as f32;
            *e = (self.ema * f64::from(*e) + (1.0 - self.ema) * pv) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_and_decay_match_diffusion_policy() {
        assert_eq!(lr_factor(0, 500, 10_000), 0.0);
        assert_eq!(lr_factor(250, 500, 10_000), 0.5);
        assert!((lr_factor(500, 500, 10_000) - 1.0).abs() < 1e-12);
        assert!(lr_factor(10_000, 500, 10_000).abs() < 1e-12);
        assert_eq!(ema_decay(0), 0.0);
        assert_eq!(ema_decay(1), 0.0);
        assert!((ema_decay(2) - 0.405).abs() < 1e-3);
        assert!((ema_decay(10) - 0.822).abs() < 1e-3);
        assert!((ema_decay(1000) - 0.9944).abs() < 1e-4);
        assert_eq!(ema_decay(10_000_000), 0.9999);
    }

    #[test]
    fn one_step_matches_the_adamw_formula() {
        let config = AdamWConfig {
            lr: 0.1,
            weight_decay: 0.01,
            ..AdamWConfig::default()
        };
        let mut opt = AdamW::new(config, vec![1.0, -2.0]);
        // The gradient of sum(p^2).
        opt.step(&[2.0, -4.0], 0.1).expect("step");
        // First step: m_hat = g, v_hat = g^2, so p <- p (1 - lr wd) - lr * sign(g).
        let p = opt.params.clone();
        assert!((p[0] - (1.0 * (1.0 - 0.001) - 0.1)).abs() < 1e-6, "{p:?}");
        assert!((p[1] - (-2.0 * (1.0 - 0.001) + 0.1)).abs() < 1e-6, "{p:?}");
        // EMA decay is 0 at the first update: the EMA is the new weight.
        assert_eq!(opt.ema, p);
        assert!(opt.step(&[1.0], 0.1).is_err());
    }
}
