//! Multi-head attention: the core shared by self- and cross-attention ([`attend`], each head's
//! `softmax(q k^T / sqrt(head width)) v`, with its backward pass), and the self-attention layer
//! of the fusion (torch's `nn.MultiheadAttention` with `batch_first`, no dropout: `in_proj` makes
//! queries, keys and values, `out_proj` mixes the heads).

use super::dense::Dense;
use crate::error::Result;
use crate::nn::spec::{weight_and_bias, LinearSpec, ParamLayout};

/// The shape of one attention: `rows` rows, each of `queries` query tokens attending to `keys`
/// key (and value) tokens, `width` values per token split into `heads` heads.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Shape {
    pub(crate) rows: usize,
    pub(crate) queries: usize,
    pub(crate) keys: usize,
    pub(crate) width: usize,
    pub(crate) heads: usize,
}

impl Shape {
    fn head_width(&self) -> usize {
        self.width / self.heads
    }

    /// Where row `b`'s head `h` of token `t` starts in a buffer of `tokens` tokens per row.
    fn at(&self, tokens: usize, b: usize, t: usize, h: usize) -> usize {
        (b * tokens + t) * self.width + h * self.head_width()
    }

    /// Where row `b`'s head `h` weights of query `i` start in the `(rows, heads, queries, keys)`
    /// attention weights.
    fn probs_at(&self, b: usize, h: usize, i: usize) -> usize {
        ((b * self.heads + h) * self.queries + i) * self.keys
    }
}

/// Each head's attention of queries `q` `(rows, queries, width)` over keys `k` and values `v`
/// `(rows, keys, width)`: the attended values `(rows, queries, width)` and the attention weights.
pub(crate) fn attend(q: &[f32], k: &[f32], v: &[f32], s: Shape) -> (Vec<f32>, Vec<f32>) {
    let dh = s.head_width();
    let scale = 1.0 / (dh as f32).sqrt();
    let mut probs = vec![0.0f32; s.rows * s.heads * s.queries * s.keys];
    let mut context = vec![0.0f32; s.rows * s.queries * s.width];
    for b in 0..s.rows {
        for h in 0..s.heads {
            for i in 0..s.queries {
                let query = &q[s.at(s.queries, b, i, h)..][..dh];
                let row = &mut probs[s.probs_at(b, h, i)..][..s.keys];
                for (j, score) in row.iter_mut().enumerate() {
                    let key = &k[s.at(s.keys, b, j, h)..][..dh];
                    *score = query.iter().zip(key).map(|(a, c)| a * c).sum::<f32>() * scale;
                }
                let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                row.iter_mut().for_each(|x| *x = (*x - max).exp());
                let sum: f32 = row.iter().sum();
                row.iter_mut().for_each(|x| *x /= sum);
                let out = &mut context[s.at(s.queries, b, i, h)..][..dh];
                for (j, &w) in row.iter().enumerate() {
                    let value = &v[s.at(s.keys, b, j, h)..][..dh];
                    out.iter_mut().zip(value).for_each(|(o, v)| *o += w * v);
                }
            }
        }
    }
    (context, probs)
}

/// The gradients of [`attend`]'s `q`, `k` and `v` given that of its attended values.
pub(crate) fn attend_backward(
    (q, k, v): (&[f32], &[f32], &[f32]),
    probs: &[f32],
    dcontext: &[f32],
    s: Shape,
) -> [Vec<f32>; 3] {
    let dh = s.head_width();
    let scale = 1.0 / (dh as f32).sqrt();
    let (mut dq, mut dk, mut dv) = (
        vec![0.0f32; q.len()],
        vec![0.0f32; k.len()],
        vec![0.0f32; v.len()],
    );
    let mut dprobs = vec![0.0f32; s.keys];
    for b in 0..s.rows {
        for h in 0..s.heads {
            for i in 0..s.queries {
                let weights = &probs[s.probs_at(b, h, i)..][..s.keys];
                let dout = &dcontext[s.at(s.queries, b, i, h)..][..dh];
                for (j, (dp, &w)) in dprobs.iter_mut().zip(weights).enumerate() {
                    let at = s.at(s.keys, b, j, h);
                    *dp = dout.iter().zip(&v[at..at + dh]).map(|(d, v)| d * v).sum();
                    dv[at..at + dh]
                        .iter_mut()
                        .zip(dout)
                        .for_each(|(dv, d)| *dv += w * d);
                }
                let weighted: f32 = dprobs.iter().zip(weights).map(|(d, w)| d * w).sum();
                let qi = s.at(s.queries, b, i, h);
                for (j, (&dp, &w)) in dprobs.iter().zip(weights).enumerate() {
                    let ds = w * (dp - weighted) * scale;
                    let kj = s.at(s.keys, b, j, h);
                    for x in 0..dh {
                        dq[qi + x] += ds * k[kj + x];
                        dk[kj + x] += ds * q[qi + x];
                    }
                }
            }
        }
    }
    [dq, dk, dv]
}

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
        crate::nn::spec::linear(&format!("{name}.out_proj"), width, width),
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
    /// Queries, keys and values, each `(rows, tokens, width)`.
    qkv: [Vec<f32>; 3],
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

    fn shape(&self, rows: usize, tokens: usize) -> Shape {
        Shape {
            rows,
            queries: tokens,
            keys: tokens,
            width: self.width,
            heads: self.heads,
        }
    }

    /// `x` holds `rows x tokens` token vectors of `width`; gives as many outputs.
    pub(crate) fn forward(&self, p: &[f32], x: &[f32], tokens: usize) -> (Vec<f32>, AttentionTape) {
        let rows = x.len() / (tokens * self.width);
        let packed = self.in_proj.forward(p, x, rows * tokens);
        // in_proj's rows hold a token's query, key and value side by side.
        let part = |k: usize| -> Vec<f32> {
            packed
                .chunks_exact(3 * self.width)
                .flat_map(|row| &row[k * self.width..(k + 1) * self.width])
                .copied()
                .collect()
        };
        let qkv = [part(0), part(1), part(2)];
        let (context, probs) = attend(&qkv[0], &qkv[1], &qkv[2], self.shape(rows, tokens));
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
        let [q, k, v] = &tape.qkv;
        let parts = attend_backward((q, k, v), &tape.probs, &dcontext, self.shape(rows, tokens));
        let w = self.width;
        let mut dpacked = Vec::with_capacity(3 * n * w);
        for t in 0..n {
            for part in &parts {
                dpacked.extend_from_slice(&part[t * w..][..w]);
            }
        }
        self.in_proj.backward(p, &tape.input, &dpacked, n, g)
    }
}
