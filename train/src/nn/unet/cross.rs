//! Cross-attention of a residual block's output to the fused tokens (`--fusion cross`): each of
//! the block's steps attends to the tokens, `delta = out(attend(q(norm(x)), kv(tokens)))`, added
//! to the block's output. `norm` is a LayerNorm over the channels, `kv` one Linear to a token's key
//! and value side by side. With its backward pass.

use super::attention::{attend, attend_backward, Shape};
use super::dense::Dense;
use super::layer_norm::{LayerNorm, NormTape};
use crate::error::Result;
use crate::nn::spec::{CrossSpec, ParamLayout};

/// One cross-attention layer.
#[derive(Debug, Clone)]
pub(super) struct CrossAttention {
    norm: LayerNorm,
    q: Dense,
    kv: Dense,
    out: Dense,
    heads: usize,
    channels: usize,
}

/// What the backward pass needs.
#[derive(Debug)]
pub(super) struct CrossTape {
    norm: NormTape,
    normed: Vec<f32>,
    /// Queries `(B, L, C)`, keys and values `(B, T, C)` each.
    qkv: [Vec<f32>; 3],
    probs: Vec<f32>,
    attended: Vec<f32>,
}

/// The shape of one pass: `batch` rows of `len` steps attending to `tokens` tokens.
#[derive(Debug, Clone, Copy)]
pub(super) struct Extent {
    pub(super) batch: usize,
    pub(super) len: usize,
    pub(super) tokens: usize,
}

impl CrossAttention {
    pub(super) fn new(layout: &ParamLayout, spec: &CrossSpec) -> Result<CrossAttention> {
        Ok(CrossAttention {
            norm: LayerNorm::new(layout, &spec.norm)?,
            q: Dense::new(layout, &spec.q)?,
            kv: Dense::new(layout, &spec.kv)?,
            out: Dense::new(layout, &spec.out)?,
            heads: spec.heads,
            channels: spec.q.outputs,
        })
    }

    fn shape(&self, e: Extent) -> Shape {
        Shape {
            rows: e.batch,
            queries: e.len,
            keys: e.tokens,
            width: self.channels,
            heads: self.heads,
        }
    }

    /// The keys and values of `context` `(B, T, width)`, each `(B, T, C)`.
    fn keys_values(&self, p: &[f32], context: &[f32], e: Extent) -> [Vec<f32>; 2] {
        let packed = self.kv.forward(p, context, e.batch * e.tokens);
        let c = self.channels;
        let part = |k: usize| -> Vec<f32> {
            packed
                .chunks_exact(2 * c)
                .flat_map(|row| &row[k * c..(k + 1) * c])
                .copied()
                .collect()
        };
        [part(0), part(1)]
    }

    /// What attending to `context` adds to `x` `(B, L, C)`, and the tape.
    pub(super) fn forward(
        &self,
        p: &[f32],
        x: &[f32],
        context: &[f32],
        e: Extent,
    ) -> (Vec<f32>, CrossTape) {
        let (normed, norm) = self.norm.forward(p, x);
        let q = self.q.forward(p, &normed, e.batch * e.len);
        let [k, v] = self.keys_values(p, context, e);
        let (attended, probs) = attend(&q, &k, &v, self.shape(e));
        let delta = self.out.forward(p, &attended, e.batch * e.len);
        let tape = CrossTape {
            norm,
            normed,
            qkv: [q, k, v],
            probs,
            attended,
        };
        (delta, tape)
    }

    /// Adds the layer's parameter gradients for the gradient `ddelta` of what it added into `g`;
    /// returns the gradients of `x` (through the norm only) and of `context`.
    pub(super) fn backward(
        &self,
        p: &[f32],
        tape: &CrossTape,
        (ddelta, context): (&[f32], &[f32]),
        e: Extent,
        g: &mut [f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let steps = e.batch * e.len;
        let dattended = self.out.backward(p, &tape.attended, ddelta, steps, g);
        let [q, k, v] = &tape.qkv;
        let [dq, dk, dv] = attend_backward((q, k, v), &tape.probs, &dattended, self.shape(e));
        let c = self.channels;
        let mut dkv = Vec::with_capacity(2 * dk.len());
        for (dk, dv) in dk.chunks_exact(c).zip(dv.chunks_exact(c)) {
            dkv.extend_from_slice(dk);
            dkv.extend_from_slice(dv);
        }
        let dcontext = self.kv.backward(p, context, &dkv, e.batch * e.tokens, g);
        let dnormed = self.q.backward(p, &tape.normed, &dq, steps, g);
        let dx = self.norm.backward(p, &tape.norm, &dnormed, g);
        (dx, dcontext)
    }
}
