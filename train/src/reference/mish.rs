//! Mish (`x * tanh(softplus(x))`) as one fused operation with a hand-written backward pass.
//!
//! candle's composite Mish overflows `exp` for x >= 89 and returns NaN gradients there; this one uses
//! `mish(x) = x * n / (n + 2)` with `n = e^x (e^x + 2)` (one `exp` per element) and is the identity
//! above x = 20, where the two agree to f32 precision.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};

use super::cpu::contiguous;
use crate::backend::activation::{mish, mish_grad};
use rayon::prelude::*;

/// Elements per parallel task.
const GRAIN: usize = 1 << 15;

struct Mish;

impl CustomOp1 for Mish {
    fn name(&self) -> &'static str {
        "mish"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = contiguous(storage, layout, "mish")?;
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(GRAIN)
            .zip(x.par_chunks(GRAIN))
            .for_each(|(y, x)| y.iter_mut().zip(x).for_each(|(y, x)| *y = mish(*x)));
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let grad = arg.apply_op2_no_bwd(&grad_res.contiguous()?, &MishBackward)?;
        Ok(Some(grad))
    }
}

struct MishBackward;

impl CustomOp2 for MishBackward {
    fn name(&self) -> &'static str {
        "mish-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = contiguous(s1, l1, "mish-backward")?;
        let g = contiguous(s2, l2, "mish-backward")?;
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(GRAIN)
            .zip(x.par_chunks(GRAIN).zip(g.par_chunks(GRAIN)))
            .for_each(|(o, (x, g))| {
                for ((o, x), g) in o.iter_mut().zip(x).zip(g) {
                    *o = g * mish_grad(*x);
                }
            });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// Mish of every element of an f32 tensor, differentiable.
pub fn apply(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(Mish)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn reference(x: f64) -> f64 {
        x * (x.exp().ln_1p()).tanh()
    }

    #[test]
    fn values_and_gradients_match_the_definition_without_nan() {
        let xs: Vec<f32> = vec![
            -30.0, -5.0, -1.0, -0.1, 0.0, 0.3, 1.0, 4.0, 19.0, 21.0, 89.0, 100.0,
        ];
        let var = Var::from_vec(xs.clone(), xs.len(), &Device::Cpu).expect("var");
        let y = apply(var.as_tensor()).expect("mish");
        let grads = y.sum_all().expect("sum").backward().expect("backward");
        let dy = grads
            .get(var.as_tensor())
            .expect("grad")
            .to_vec1::<f32>()
            .expect("vec");
        let y = y.to_vec1::<f32>().expect("vec");
        for (i, x) in xs.iter().map(|x| f64::from(*x)).enumerate() {
            let expected = if x > 80.0 { x } else { reference(x) };
            assert!(
                (f64::from(y[i]) - expected).abs() < 1e-5 * (1.0 + x.abs()),
                "mish({x})"
            );
            let h = 1e-4;
            let numeric = if x > 80.0 {
                1.0
            } else {
                (reference(x + h) - reference(x - h)) / (2.0 * h)
            };
            assert!(
                (f64::from(dy[i]) - numeric).abs() < 1e-4,
                "mish'({x}) = {}",
                dy[i]
            );
        }
    }
}
