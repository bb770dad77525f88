//! ConditionalResidualBlock1D with FiLM (and, under `--fusion cross`, cross-attention to the
//! context's tokens after it), and the arguments its passes share.

use rayon::prelude::*;

use super::block::{Block, BlockTape, Conv};
use super::cross::{CrossAttention, CrossTape, Extent};
use super::dense::Dense;
use crate::backend::bias::add_into;
use crate::backend::samples_per_task;
use crate::error::Result;
use crate::nn::spec::{ParamLayout, ResidualSpec};

/// ConditionalResidualBlock1D: `block1(scale * block0(x) + bias) + residual(x)`, FiLM terms from
/// `Linear(Mish(cond))`.
#[derive(Debug, Clone)]
pub(super) struct Residual {
    pub(super) blocks: [Block; 2],
    pub(super) film: Dense,
    pub(super) residual: Option<Conv>,
    pub(super) cross: Option<CrossAttention>,
    pub(super) outputs: usize,
}

#[derive(Debug)]
pub(super) struct ResidualTape {
    pub(super) blocks: [BlockTape; 2],
    /// block0's output, before FiLM.
    pub(super) first: Vec<f32>,
    /// `(B, 2 C)`: scale, then bias.
    pub(super) film: Vec<f32>,
    /// The cross-attention's, when the block has one.
    pub(super) cross: Option<CrossTape>,
}

impl Residual {
    pub(super) fn new(layout: &ParamLayout, spec: &ResidualSpec) -> Result<Residual> {
        Ok(Residual {
            blocks: [
                Block::new(layout, &spec.blocks[0])?,
                Block::new(layout, &spec.blocks[1])?,
            ],
            film: Dense::new(layout, &spec.cond_encoder)?,
            residual: spec
                .residual_conv
                .as_ref()
                .map(|conv| Conv::new(layout, conv))
                .transpose()?,
            cross: spec
                .cross
                .as_ref()
                .map(|cross| CrossAttention::new(layout, cross))
                .transpose()?,
            outputs: spec.blocks[1].conv.outputs,
        })
    }

    pub(super) fn forward(&self, pass: &Pass, x: Vec<f32>, len: usize) -> (Vec<f32>, ResidualTape) {
        let (p, batch, mish_cond) = (pass.p, pass.batch, pass.mish_cond);
        let c = self.outputs;
        let skip = self
            .residual
            .as_ref()
            .map(|conv| conv.forward(p, &x, batch, len));
        let (first, tape0) = self.blocks[0].forward(p, x, batch, len);
        let film = self.film.forward(p, mish_cond, batch);
        let mut h = vec![0.0; first.len()];
        h.par_chunks_mut(len * c)
            .zip(first.par_chunks(len * c))
            .zip(film.par_chunks(2 * c))
            .with_min_len(samples_per_task(len * c))
            .for_each(|((hb, fb), film_b)| {
                let (scale, bias) = film_b.split_at(c);
                for (hr, fr) in hb.chunks_exact_mut(c).zip(fb.chunks_exact(c)) {
                    for (((v, f), s), b) in hr.iter_mut().zip(fr).zip(scale).zip(bias) {
                        *v = f * s + b;
                    }
                }
            });
        let (mut out, tape1) = self.blocks[1].forward(p, h, batch, len);
        // The skip: the 1x1 convolution's output, or the block's input itself.
        add_into(&mut out, skip.as_deref().unwrap_or(&tape0.input));
        let cross = self.cross.as_ref().map(|cross| {
            let (delta, tape) = cross.forward(p, &out, pass.context, pass.extent(len));
            add_into(&mut out, &delta);
            tape
        });
        (
            out,
            ResidualTape {
                blocks: [tape0, tape1],
                first,
                film,
                cross,
            },
        )
    }

    /// Returns `dx`; adds the condition's and the context's gradients to `dcond`.
    pub(super) fn backward(
        &self,
        pass: &Pass,
        tape: &ResidualTape,
        dout: &[f32],
        len: usize,
        dcond: &mut CondGrads,
        g: &mut [f32],
    ) -> Vec<f32> {
        let (p, batch, mish_cond) = (pass.p, pass.batch, pass.mish_cond);
        let c = self.outputs;
        // Through the cross-attention: the block's output went on unchanged and into the layer.
        let through;
        let dout = match (&self.cross, &tape.cross) {
            (Some(cross), Some(cross_tape)) => {
                let (dx, dcontext) =
                    cross.backward(p, cross_tape, (dout, pass.context), pass.extent(len), g);
                add_into(&mut dcond.context, &dcontext);
                let mut sum = dout.to_vec();
                add_into(&mut sum, &dx);
                through = sum;
                &through
            }
            _ => dout,
        };
        let dh = self.blocks[1].backward(p, &tape.blocks[1], dout, batch, len, g);
        let mut dfilm = vec![0.0; batch * 2 * c];
        let mut dfirst = vec![0.0; dh.len()];
        dfirst
            .par_chunks_mut(len * c)
            .zip(dfilm.par_chunks_mut(2 * c))
            .with_min_len(samples_per_task(len * c))
            .enumerate()
            .for_each(|(b, (dfb, dfilm_b))| {
                let (dscale, dbias) = dfilm_b.split_at_mut(c);
                let scale = &tape.film[b * 2 * c..b * 2 * c + c];
                let rows = b * len * c..(b + 1) * len * c;
                for ((dr, hr), fr) in dh[rows.clone()]
                    .chunks_exact(c)
                    .zip(tape.first[rows].chunks_exact(c))
                    .zip(dfb.chunks_exact_mut(c))
                {
                    for ch in 0..c {
                        dscale[ch] += dr[ch] * hr[ch];
                        dbias[ch] += dr[ch];
                        fr[ch] = dr[ch] * scale[ch];
                    }
                }
            });
        let dfilm_cond = self.film.backward(p, mish_cond, &dfilm, batch, g);
        add_into(&mut dcond.mish_cond, &dfilm_cond);
        let mut dx = self.blocks[0].backward(p, &tape.blocks[0], &dfirst, batch, len, g);
        match &self.residual {
            Some(conv) => {
                let dskip = conv.backward(p, &tape.blocks[0].input, batch, len, dout, g);
                add_into(&mut dx, &dskip);
            }
            None => add_into(&mut dx, dout),
        }
        dx
    }
}

/// The shared arguments of the residual blocks' passes.
pub(super) struct Pass<'a> {
    pub(super) p: &'a [f32],
    pub(super) batch: usize,
    pub(super) mish_cond: &'a [f32],
    /// The context's tokens, `(B, T, width)` (empty without cross-attention).
    pub(super) context: &'a [f32],
    /// T.
    pub(super) tokens: usize,
}

impl Pass<'_> {
    fn extent(&self, len: usize) -> Extent {
        Extent {
            batch: self.batch,
            len,
            tokens: self.tokens,
        }
    }
}

/// The gradients the residual blocks' backward passes add up: of the Mish of the FiLM condition,
/// and of the context's tokens.
pub(super) struct CondGrads {
    pub(super) mish_cond: Vec<f32>,
    pub(super) context: Vec<f32>,
}
