//! AdamW (decoupled weight decay, as torch) fused with the EMA update into one in-place pass per
//! parameter, and diffusion_policy's learning-rate schedule (linear warmup, then cosine).

use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp1, Layout, Storage, Tensor, Var};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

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

/// Moments and EMA weights of one parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamState {
    /// First moment.
    pub m: Vec<f32>,
    /// Second moment.
    pub v: Vec<f32>,
    /// Exponential moving average of the parameter.
    pub ema: Vec<f32>,
}

/// The optimizer over a model's vars (in name order) with their states.
#[derive(Debug)]
pub struct AdamW {
    config: AdamWConfig,
    vars: Vec<(String, Var)>,
    /// Per-var state, in the order of the vars.
    pub states: Vec<ParamState>,
    /// Optimizer steps taken.
    pub step: usize,
}

impl AdamW {
    /// Fresh moments; the EMA starts as a copy of the weights.
    pub fn new(config: AdamWConfig, vars: Vec<(String, Var)>) -> Result<AdamW> {
        let states = vars
            .iter()
            .map(|(_, var)| {
                let ema = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
                Ok(ParamState {
                    m: vec![0.0; ema.len()],
                    v: vec![0.0; ema.len()],
                    ema,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(AdamW {
            config,
            vars,
            states,
            step: 0,
        })
    }

    /// The vars, in name order.
    pub fn vars(&self) -> &[(String, Var)] {
        &self.vars
    }

    /// One update with learning rate `lr`, then the EMA update, in place.
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<()> {
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        let update = Update {
            lr,
            beta1: c.beta1,
            beta2: c.beta2,
            eps: c.eps,
            decay: 1.0 - lr * c.weight_decay,
            correction1: 1.0 - c.beta1.powi(t),
            correction2_sqrt: (1.0 - c.beta2.powi(t)).sqrt(),
            ema: ema_decay(self.step - 1),
        };
        self.vars
            .par_iter()
            .zip(self.states.par_iter_mut())
            .try_for_each(|((name, var), state)| -> Result<()> {
                let grad = grads
                    .get(var.as_tensor())
                    .ok_or_else(|| Error::Invalid(format!("no gradient for parameter `{name}`")))?;
                let grad = grad.contiguous()?;
                let (storage, layout) = grad.storage_and_layout();
                let grad = match &*storage {
                    Storage::Cpu(cpu) => crate::cpu::contiguous(cpu, layout, "adamw")?,
                    _ => return Err(Error::Invalid("AdamW runs on the CPU only".into())),
                };
                var.as_tensor().inplace_op1(&ParamUpdate {
                    update,
                    grad,
                    state: RefCell::new(state),
                })?;
                Ok(())
            })
    }

    /// The EMA weights as tensors, in var order.
    pub fn ema_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        self.vars
            .iter()
            .zip(&self.states)
            .map(|((name, var), state)| {
                let t = Tensor::from_slice(
                    &state.ema,
                    var.as_tensor().dims(),
                    &candle_core::Device::Cpu,
                )?;
                Ok((name.clone(), t))
            })
            .collect()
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

struct ParamUpdate<'a> {
    update: Update,
    grad: &'a [f32],
    state: RefCell<&'a mut ParamState>,
}

impl InplaceOp1 for ParamUpdate<'_> {
    fn name(&self) -> &'static str {
        "adamw-ema"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> candle_core::Result<()> {
        let CpuStorage::F32(data) = storage else {
            return Err(candle_core::Error::Msg(
                "adamw: parameters must be f32".into(),
            ));
        };
        let Some((start, end)) = layout.contiguous_offsets() else {
            return Err(candle_core::Error::Msg(
                "adamw: parameter is not contiguous".into(),
            ));
        };
        let u = self.update;
        let mut state = self.state.borrow_mut();
        let ParamState { m, v, ema } = &mut **state;
        let step_size = u.lr / u.correction1;
        for ((((p, g), m), v), e) in data[start..end]
            .iter_mut()
            .zip(self.grad)
            .zip(m.iter_mut())
            .zip(v.iter_mut())
            .zip(ema.iter_mut())
        {
            let g = f64::from(*g);
            let mut pv = f64::from(*p) * u.decay;
            let mv = u.beta1 * f64::from(*m) + (1.0 - u.beta1) * g;
            let vv = u.beta2 * f64::from(*v) + (1.0 - u.beta2) * g * g;
            pv -= step_size * mv / (vv.sqrt() / u.correction2_sqrt + u.eps);
            *m = mv as f32;
            *v = vv as f32;
            *p = pv as f32;
            *e = (u.ema * f64::from(*e) + (1.0 - u.ema) * pv) as f32;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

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
        let var = Var::from_vec(vec![1.0f32, -2.0], 2, &Device::Cpu).expect("var");
        let loss = var.as_tensor().sqr().expect("sqr").sum_all().expect("sum");
        let grads = loss.backward().expect("backward");
        let config = AdamWConfig {
            lr: 0.1,
            weight_decay: 0.01,
            ..AdamWConfig::default()
        };
        let mut opt = AdamW::new(config, vec![("w".into(), var.clone())]).expect("opt");
        opt.step(&grads, 0.1).expect("step");
        // First step: m_hat = g, v_hat = g^2, so p <- p (1 - lr wd) - lr * sign(g).
        let p = var.as_tensor().to_vec1::<f32>().expect("vec");
        assert!((p[0] - (1.0 * (1.0 - 0.001) - 0.1)).abs() < 1e-6, "{p:?}");
        assert!((p[1] - (-2.0 * (1.0 - 0.001) + 0.1)).abs() < 1e-6, "{p:?}");
        // EMA decay is 0 at the first update: the EMA is the new weight.
        assert_eq!(opt.states[0].ema, p);
    }
}
