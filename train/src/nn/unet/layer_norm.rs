//! LayerNorm over each row's last dimension (torch's `nn.LayerNorm(width)`, eps 1e-5), with its
//! backward pass.

use crate::error::Result;
use crate::nn::spec::{NormSpec, ParamLayout, Slot};

/// torch's default epsilon.
const EPS: f64 = 1e-5;

/// One LayerNorm's parameters.
#[derive(Debug, Clone)]
pub(crate) struct LayerNorm {
    weight: Slot,
    bias: Slot,
    width: usize,
}

/// What the backward pass needs: every normalized value and each row's `1 / std`.
#[derive(Debug)]
pub(crate) struct NormTape {
    normed: Vec<f32>,
    inv_std: Vec<f32>,
}

impl LayerNorm {
    /// The LayerNorm of `spec` (a [`NormSpec`] of one group) in `layout`.
    pub(crate) fn new(layout: &ParamLayout, spec: &NormSpec) -> Result<LayerNorm> {
        Ok(LayerNorm {
            weight: layout.slot(&spec.weight.name)?,
            bias: layout.slot(&spec.bias.name)?,
            width: spec.weight.shape[0],
        })
    }

    /// `(x - mean) / sqrt(var + eps) * weight + bias`, row by row.
    pub(crate) fn forward(&self, p: &[f32], x: &[f32]) -> (Vec<f32>, NormTape) {
        let (gamma, beta) = (self.weight.of(p), self.bias.of(p));
        let rows = x.len() / self.width;
        let mut normed = Vec::with_capacity(x.len());
        let mut inv_std = Vec::with_capacity(rows);
        let mut y = Vec::with_capacity(x.len());
        for row in x.chunks_exact(self.width) {
            let n = self.width as f64;
            let mean = row.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
            let var = row
                .iter()
                .map(|&v| (f64::from(v) - mean).powi(2))
                .sum::<f64>()
                / n;
            let inv = 1.0 / (var + EPS).sqrt();
            inv_std.push(inv as f32);
            for ((&v, g), b) in row.iter().zip(gamma).zip(beta) {
                let h = ((f64::from(v) - mean) * inv) as f32;
                normed.push(h);
                y.push(h * g + b);
            }
        }
        (y, NormTape { normed, inv_std })
    }

    /// Adds the weight and bias gradients for output gradient `dy` into `g`; returns `dx`.
    pub(crate) fn backward(
        &self,
        p: &[f32],
        tape: &NormTape,
        dy: &[f32],
        g: &mut [f32],
    ) -> Vec<f32> {
        let gamma = self.weight.of(p);
        let width = self.width;
        {
            let (dgamma, dbeta) = Slot::pair_mut(g, self.weight, self.bias);
            for (row_dy, row_h) in dy.chunks_exact(width).zip(tape.normed.chunks_exact(width)) {
                for i in 0..width {
                    dgamma[i] += row_dy[i] * row_h[i];
                    dbeta[i] += row_dy[i];
                }
            }
        }
        let mut dx = Vec::with_capacity(dy.len());
        for ((row_dy, row_h), &inv) in dy
            .chunks_exact(width)
            .zip(tape.normed.chunks_exact(width))
            .zip(&tape.inv_std)
        {
            let dh: Vec<f64> = row_dy
                .iter()
                .zip(gamma)
                .map(|(d, g)| f64::from(d * g))
                .collect();
            let n = width as f64;
            let mean_dh = dh.iter().sum::<f64>() / n;
            let mean_dh_h = dh
                .iter()
                .zip(row_h)
                .map(|(d, &h)| d * f64::from(h))
                .sum::<f64>()
                / n;
            dx.extend(
                dh.iter().zip(row_h).map(|(d, &h)| {
                    (f64::from(inv) * (d - mean_dh - f64::from(h) * mean_dh_h)) as f32
                }),
            );
        }
        dx
    }
}
