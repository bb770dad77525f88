//! Multi-head self-attention over each row's tokens (torch's `nn.MultiheadAttention` with
//! `batch_first`, no dropout): `in_proj` makes queries, keys and values, each head attends with
//! `softmax(q k^T / sqrt(head width))`, `out_proj` mixes the heads. With its backward pass.

use crate::error::Result;
use crate::net::dense::Dense;
use crate::spec::{weight_and_bias, LinearSpec, ParamLayout};

/// The parameters of one attention layer named `name`: `{name}.in_proj_weight` `(3 d, d)`,
/// `{name}.in_proj_bias`, `{name}.out_proj.weight` `(d, d)` and `{name}.out_proj.bias`.
pub(crate) fn specs(name: &str, width: usize) -> [LinearSpec; 2] {
    let (mut weight, mut bias) = weight_and_bias(name, vec![3 * width, width], 3 * width, width);
    weight.name = format!("{name}.in_proj_weight");
    bias.name = format!("{name}.in_proj_bias");
    let in_proj = LinearSpec {
        weight,
        bias,
        inputs: width,
        outputs: 3 * width,
    };
    [
        in_proj,
        crate::spec::linear(&format!("{name}.out_proj"), width, width),
    ]
}

/// One self-attention layer.
#[derive(Debug, Clone)]
pub(crate) struct SelfAttention {
    in_proj: Dense,
    out_proj: Dense,
    heads: usize,
    width: usize,
}

/// What the backward pass needs.
#[derive(Debug)]
pub(crate) struct AttentionTape {
    input: Vec<f32>,
    qkv: Vec<f32>,
    /// `(rows, heads, tokens, tokens)` attention weights.
    probs: Vec<f32>,
    context: Vec<f32>,
}

impl SelfAttention {
    pub(crate) fn new(
        layout: &ParamLayout,
        [in_proj, out_proj]: &[LinearSpec; 2],
        heads: usize,
    ) -> Result<SelfAttention> {
        Ok(SelfAttention {
            in_proj: Dense::new(layout, in_proj)?,
            out_proj: Dense::new(layout, out_proj)?,
            heads,
            width: out_proj.outputs,
        })
    }

    fn head_width(&self) -> usize {
        self.width / self.heads
    }

    /// Query `i`, key or value (`part` 0, 1, 2) of token `t` of row `b`, head `h`, in `qkv`.
    fn at(&self, part: usize, tokens: usize, b: usize, t: usize, h: usize) -> usize {
        (b * tokens + t) * 3 * self.width + part * self.width + h * self.head_width()
    }

    /// `x` holds `rows x tokens` token vectors of `width`; gives as many outputs.
    pub(crate) fn forward(&self, p: &[f32], x: &[f32], tokens: usize) -> (Vec<f32>, AttentionTape) {
        let rows = x.len() / (tokens * self.width);
        let qkv = self.in_proj.forward(p, x, rows * tokens);
        let dh = self.head_width();
        let scale = 1.0 / (dh as f32).sqrt();
        let mut probs = vec![0.0f32; rows * self.heads * tokens * tokens];
        let mut context = vec![0.0f32; rows * tokens * self.width];
        for b in 0..rows {
            for h in 0..self.heads {
                for i in 0..tokens {
                    let q = &qkv[self.at(0, tokens, b, i, h)..][..dh];
                    let row = &mut probs[((b * self.heads + h) * tokens + i) * tokens..][..tokens];
                    for (j, s) in row.iter_mut().enumerate() {
                        let k = &qkv[self.at(1, tokens, b, j, h)..][..dh];
                        *s = q.iter().zip(k).map(|(a, c)| a * c).sum::<f32>() * scale;
                    }
                    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    row.iter_mut().for_each(|s| *s = (*s - max).exp());
                    let sum: f32 = row.iter().sum();
                    row.iter_mut().for_each(|s| *s /= sum);
                    let out = &mut context[(b * tokens + i) * self.width + h * dh..][..dh];
                    for (j, &w) in row.iter().enumerate() {
                        let v = &qkv[self.at(2, tokens, b, j, h)..][..dh];
                        out.iter_mut().zip(v).for_each(|(o, v)| *o += w * v);
                    }
                }
            }
        }
        let y = self.out_proj.forward(p, &context, rows * tokens);
        let tape = AttentionTape {
            input: x.to_vec(),
            qkv,
            probs,
            context,
        };
        (y, tape)
    }

    /// Adds the layer's parameter gradients for output gradient `dy` into `g`; returns `dx`.
    pub(crate) fn backward(
        &self,
        p: &[f32],
        tape: &AttentionTape,
        dy: &[f32],
        tokens: usize,
        g: &mut [f32],
    ) -> Vec<f32> {
        let rows = dy.len() / (tokens * self.width);
        let n = rows * tokens;
        let dcontext = self.out_proj.backward(p, &tape.context, dy, n, g);
        let dh = self.head_width();
        let scale = 1.0 / (dh as f32).sqrt();
        let mut dqkv = vec![0.0f32; tape.qkv.len()];
        let mut dprobs = vec![0.0f32; tokens];
        for b in 0..rows {
            for h in 0..self.heads {
                for i in 0..tokens {
                    let probs =
                        &tape.probs[((b * self.heads + h) * tokens + i) * tokens..][..tokens];
                    let dout = &dcontext[(b * tokens + i) * self.width + h * dh..][..dh];
                    for (j, (dp, &w)) in dprobs.iter_mut().zip(probs).enumerate() {
                        let v = self.at(2, tokens, b, j, h);
                        *dp = dout
                            .iter()
                            .zip(&tape.qkv[v..v + dh])
                            .map(|(d, v)| d * v)
                            .sum();
                        dqkv[v..v + dh]
                            .iter_mut()
                            .zip(dout)
                            .for_each(|(dv, d)| *dv += w * d);
                    }
                    let weighted: f32 = dprobs.iter().zip(probs).map(|(d, w)| d * w).sum();
                    let q = self.at(0, tokens, b, i, h);
                    for (j, (&dp, &w)) in dprobs.iter().zip(probs).enumerate() {
                        let ds = w * (dp - weighted) * scale;
                        let k = self.at(1, tokens, b, j, h);
                        for x in 0..dh {
                            dqkv[q + x] += ds * tape.qkv[k + x];
                            dqkv[k + x] += ds * tape.qkv[q + x];
                        }
                    }
                }
            }
        }
        self.in_proj.backward(p, &tape.input, &dqkv, n, g)
    }
}
