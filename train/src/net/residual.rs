//! ConditionalResidualBlock1D with FiLM, and the arguments its passes share.

use rayon::prelude::*;

use super::block::{Block, BlockTape, Conv};
use super::dense::Dense;
use crate::error::Result;
use crate::kernels::add_into;
use crate::kernels::samples_per_task;
use crate::spec::{ParamLayout, ResidualSpec};

/// ConditionalResidualBlock1D: `block1(scale * block0(x) + bias) + residual(x)`, FiLM terms from
/// `Linear(Mish(cond))`.
#[derive(Debug, Clone)]
pub(super) struct Residual {
    pub(super) blocks: [Block; 2],
    pub(super) film: Dense,
    pub(super) residual: Option<Conv>,
    pub(super) outputs: usize,
}

#[derive(Debug)]
pub(super) struct ResidualTape {
    pub(super) blocks: [BlockTape; 2],
    /// block0's output, before FiLM.
    pub(super) first: Vec<f32>,
    /// `(B, 2 C)`: scale, then bias.
    pub(super) film: Vec<f32>,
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
        (
            out,
            ResidualTape {
                blocks: [tape0, tape1],
                first,
                film,
            },
        )
    }

    /// Returns `dx`; adds the condition's gradient to `dmish_cond`.
    pub(super) fn backward(
        &self,
        pass: &Pass,
        tape: &ResidualTape,
        dout: &[f32],
        len: usize,
        dmish_cond: &mut [f32],
        g: &mut [f32],
    ) -> Vec<f32> {
        let (p, batch, mish_cond) = (pass.p, pass.batch, pass.mish_cond);
        let c = self.outputs;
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
        let dcond = self.film.backward(p, mish_cond, &dfilm, batch, g);
        add_into(dmish_cond, &dcond);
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
}
