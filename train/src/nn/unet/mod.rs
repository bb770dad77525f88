//! The U-Net (ConditionalUnet1D, defined in [`crate::nn::spec`]; the candle graph `reference::unet` is the same
//! network) on plain `f32` buffers, with a hand-written backward pass: what training and sampling
//! run, one file per layer (`dense`, `block`, `residual`, `upsample`, `level`; `cross`, `attention`
//! and `layer_norm` for `--fusion cross`, the last two shared with the fusion). The parameters are
//! one flat vector in [`UnetConfig::param_specs`] order (torch layouts), activations are
//! channels-last `(B, L, C)` with the batch folded into the rows of every matrix product.
//!
//! The forward pass keeps what the backward pass needs (a [`Tape`]); the backward pass returns the
//! gradient of every parameter in the same flat layout. Checked against PyTorch's autograd
//! (`tests/unet_parity.rs`) and against candle's graph (`reference/unet.rs`) in `net/tests.rs`.

use crate::backend::activation::{mish, mish_grad};
use crate::error::{Error, Result};
use crate::nn::spec::{step_embedding_values, LevelSpec, ParamLayout, UnetConfig};

pub(crate) mod attention;
mod block;
mod cross;
pub(crate) mod dense;
pub(crate) mod layer_norm;
mod level;
mod residual;
mod upsample;

use block::{Block, BlockTape, Conv};
use dense::Dense;
use level::{Level, LevelTape};
use residual::{CondGrads, Pass, Residual, ResidualTape};

/// The inputs of one forward pass.
#[derive(Debug, Clone, Copy)]
pub struct NetInput<'a> {
    /// `(B, horizon, input_dim)` noisy chunks.
    pub sample: &'a [f32],
    /// The diffusion step of each row.
    pub timesteps: &'a [f32],
    /// `(B, condition_width)`: each row's global condition (stacked observations, or the fused
    /// condition), then under `--fusion cross` the tokens the blocks attend to.
    pub global_cond: &'a [f32],
    /// Steps per chunk.
    pub horizon: usize,
}

/// What [`Network::forward`] keeps for [`Network::backward`].
#[derive(Debug)]
pub struct Tape {
    batch: usize,
    horizon: usize,
    embedding: Vec<f32>,
    /// The step encoder's hidden layer, before and after Mish.
    hidden: Vec<f32>,
    activated: Vec<f32>,
    cond: Vec<f32>,
    mish_cond: Vec<f32>,
    /// The context's tokens, `(B, T, width)` (empty without cross-attention).
    context: Vec<f32>,
    down: Vec<LevelTape>,
    mid: Vec<ResidualTape>,
    up: Vec<LevelTape>,
    final_block: BlockTape,
    final_input: Vec<f32>,
}

/// The U-Net's structure over a [`ParamLayout`]; the values come with each call.
#[derive(Debug, Clone)]
pub struct Network {
    config: UnetConfig,
    layout: ParamLayout,
    step_encoder: [Dense; 2],
    down: Vec<Level>,
    mid: [Residual; 2],
    up: Vec<Level>,
    final_block: Block,
    final_conv: Conv,
}

impl Network {
    /// The network of `config`, its parameters found once in the layout of [`UnetConfig::spec`].
    pub fn new(config: &UnetConfig) -> Result<Network> {
        let spec = config.spec();
        let layout = ParamLayout::new(spec.params());
        let l = &layout;
        let levels = |specs: &[LevelSpec]| -> Result<Vec<Level>> {
            specs.iter().map(|level| Level::new(l, level)).collect()
        };
        Ok(Network {
            config: config.clone(),
            step_encoder: [
                Dense::new(l, &spec.step_encoder[0])?,
                Dense::new(l, &spec.step_encoder[1])?,
            ],
            down: levels(&spec.down)?,
            mid: [
                Residual::new(l, &spec.mid[0])?,
                Residual::new(l, &spec.mid[1])?,
            ],
            up: levels(&spec.up)?,
            final_block: Block::new(l, &spec.final_block)?,
            final_conv: Conv::new(l, &spec.final_conv)?,
            layout,
        })
    }

    /// The shape it was built with.
    pub fn config(&self) -> &UnetConfig {
        &self.config
    }

    /// Where each parameter lives in the flat vector.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    fn check_params(&self, params: &[f32]) -> Result<()> {
        if params.len() != self.layout.total() {
            return Err(Error::Shape {
                what: "U-Net".into(),
                unit: "parameter",
                got: params.len(),
                expected: self.layout.total(),
            });
        }
        Ok(())
    }

    fn check(&self, params: &[f32], input: &NetInput) -> Result<usize> {
        let (d, width) = (self.config.input_dim, self.config.condition_width());
        let n = input.timesteps.len();
        self.check_params(params)?;
        let h = input.horizon;
        if input.sample.len() != n * h * d {
            return Err(Error::Shape {
                what: format!("U-Net input ({n} samples of {h} x {d})"),
                unit: "sample",
                got: input.sample.len(),
                expected: n * h * d,
            });
        }
        if input.global_cond.len() != n * width {
            return Err(Error::Shape {
                what: format!("U-Net input ({n} samples)"),
                unit: "condition",
                got: input.global_cond.len(),
                expected: n * width,
            });
        }
        self.config.validate(input.horizon)?;
        Ok(n)
    }

    /// The prediction for `input` (the sample's shape), with the tape for [`Network::backward`].
    pub fn forward(&self, params: &[f32], input: &NetInput) -> Result<(Vec<f32>, Tape)> {
        on_worker(|| self.forward_on_worker(params, input))
    }

    fn forward_on_worker(&self, params: &[f32], input: &NetInput) -> Result<(Vec<f32>, Tape)> {
        let batch = self.check(params, input)?;
        let p = params;
        let d = self.config.step_embed_dim;
        let embedding = step_embedding_values(input.timesteps, d);
        let hidden = self.step_encoder[0].forward(p, &embedding, batch);
        let activated: Vec<f32> = hidden.iter().map(|v| mish(*v)).collect();
        let step = self.step_encoder[1].forward(p, &activated, batch);
        let (width, row_width) = (self.config.global_cond_dim, self.config.condition_width());
        let mut cond = Vec::with_capacity(batch * (d + width));
        let mut context = Vec::with_capacity(batch * (row_width - width));
        for row in 0..batch {
            let given = &input.global_cond[row * row_width..][..row_width];
            cond.extend_from_slice(&step[row * d..(row + 1) * d]);
            cond.extend_from_slice(&given[..width]);
            context.extend_from_slice(&given[width..]);
        }
        let mish_cond: Vec<f32> = cond.iter().map(|v| mish(*v)).collect();
        let pass = Pass {
            p,
            batch,
            mish_cond: &mish_cond,
            context: &context,
            tokens: self.config.context.map_or(0, |c| c.tokens),
        };
        let mut x = input.sample.to_vec();
        let mut len = input.horizon;
        let mut down = Vec::with_capacity(self.down.len());
        for level in &self.down {
            let (next, tape) = level.forward(&pass, x, len);
            (x, len) = (next, level.next_len(len));
            down.push(tape);
        }
        let mut mid = Vec::with_capacity(2);
        for block in &self.mid {
            let (h, tape) = block.forward(&pass, x, len);
            x = h;
            mid.push(tape);
        }
        // The up path takes the deepest skip first; the first level's output is never a skip.
        let mut up = Vec::with_capacity(self.up.len());
        for (level, skip) in self.up.iter().zip(down.iter().rev()) {
            let joined = concat_channels(&x, &skip.output, batch * len);
            let (next, tape) = level.forward(&pass, joined, len);
            (x, len) = (next, level.next_len(len));
            up.push(tape);
        }
        let (h, final_block) = self.final_block.forward(p, x, batch, len);
        let out = self.final_conv.forward(p, &h, batch, len);
        Ok((
            out,
            Tape {
                batch,
                horizon: input.horizon,
                embedding,
                hidden,
                activated,
                cond,
                mish_cond,
                context,
                down,
                mid,
                up,
                final_block,
                final_input: h,
            },
        ))
    }

    /// The gradient of every parameter (flat, in layout order) given the gradient `dout` of the
    /// loss with respect to the forward pass's output.
    pub fn backward(&self, params: &[f32], tape: &Tape, dout: &[f32]) -> Result<Vec<f32>> {
        self.backward_with_condition(params, tape, dout)
            .map(|(grads, _)| grads)
    }

    /// [`Network::backward`], and the gradient of the condition (`(B, condition_width)`, the
    /// global condition and the context's tokens), which an encoder in front of the U-Net trains
    /// on.
    pub fn backward_with_condition(
        &self,
        params: &[f32],
        tape: &Tape,
        dout: &[f32],
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        on_worker(|| self.backward_on_worker(params, tape, dout))
    }

    fn backward_on_worker(
        &self,
        params: &[f32],
        tape: &Tape,
        dout: &[f32],
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let p = params;
        let batch = tape.batch;
        let horizon = tape.horizon;
        self.check_params(p)?;
        let dim = self.config.input_dim;
        if dout.len() != batch * horizon * dim {
            return Err(Error::Shape {
                what: format!("U-Net backward ({batch} samples of {horizon} x {dim})"),
                unit: "output gradient",
                got: dout.len(),
                expected: batch * horizon * dim,
            });
        }
        let mut g = vec![0.0; self.layout.total()];
        let mc = &tape.mish_cond;
        let mut dcond = CondGrads {
            mish_cond: vec![0.0; mc.len()],
            context: vec![0.0; tape.context.len()],
        };
        let len = horizon;
        let dh = self
            .final_conv
            .backward(p, &tape.final_input, batch, len, dout, &mut g);
        let mut dx = self
            .final_block
            .backward(p, &tape.final_block, &dh, batch, len, &mut g);
        let pass = Pass {
            p,
            batch,
            mish_cond: mc,
            context: &tape.context,
            tokens: self.config.context.map_or(0, |c| c.tokens),
        };
        // Up path in reverse: each level's input was [x, skip] along the channels. Up level j's
        // skip was down level `levels - 1 - j`'s output.
        let levels = self.down.len();
        let mut dskips: Vec<Option<Vec<f32>>> = (0..levels).map(|_| None).collect();
        for (j, (level, lt)) in self.up.iter().zip(&tape.up).enumerate().rev() {
            let djoined = level.backward(&pass, lt, dx, None, &mut dcond, &mut g);
            let skip_width = level.blocks[0].blocks[0].conv.channels / 2;
            let (d_x, d_skip) = split_channels(&djoined, batch * lt.len, skip_width);
            dx = d_x;
            dskips[levels - 1 - j] = Some(d_skip);
        }
        let mid_len = tape.down.last().map_or(horizon, |l| l.len);
        for (block, bt) in self.mid.iter().zip(&tape.mid).rev() {
            dx = block.backward(&pass, bt, &dx, mid_len, &mut dcond, &mut g);
        }
        for ((level, lt), dskip) in self.down.iter().zip(&tape.down).zip(&dskips).rev() {
            dx = level.backward(&pass, lt, dx, dskip.as_deref(), &mut dcond, &mut g);
        }
        // The condition: Mish(cat(step encoder(embedding), global_cond)); the step part goes on
        // to the step encoder, the global part is returned, each row followed by its context's.
        let d = self.config.step_embed_dim;
        let width = self.config.global_cond_dim;
        let cond_width = d + width;
        let tokens_width = self.config.condition_width() - width;
        let mut dstep = Vec::with_capacity(batch * d);
        let mut dglobal = Vec::with_capacity(batch * (width + tokens_width));
        for (row, (dr, cr)) in dcond
            .mish_cond
            .chunks_exact(cond_width)
            .zip(tape.cond.chunks_exact(cond_width))
            .enumerate()
        {
            let through = |from: std::ops::Range<usize>, to: &mut Vec<f32>| {
                to.extend(
                    dr[from.clone()]
                        .iter()
                        .zip(&cr[from])
                        .map(|(g, c)| g * mish_grad(*c)),
                );
            };
            through(0..d, &mut dstep);
            through(d..cond_width, &mut dglobal);
            dglobal.extend_from_slice(&dcond.context[row * tokens_width..][..tokens_width]);
        }
        let dactivated = self.step_encoder[1].backward(p, &tape.activated, &dstep, batch, &mut g);
        let dhidden: Vec<f32> = dactivated
            .iter()
            .zip(&tape.hidden)
            .map(|(g, h)| g * mish_grad(*h))
            .collect();
        self.step_encoder[0].backward(p, &tape.embedding, &dhidden, batch, &mut g);
        Ok((g, dglobal))
    }
}

/// Runs `pass` on one of rayon's threads (at once if already on one). The passes' parallel loops
/// then start from a thread of the pool, so with one thread they run inline instead of handing
/// every loop to a worker and waiting for it (thousands of thread switches per step). Callers that
/// run many passes (training, sampling) run their whole loop through it, so that they too hand over
/// once.
pub(crate) fn on_worker<R: Send>(pass: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| pass())
}

/// `[a, b]` along the channels of `rows` rows.
fn concat_channels(a: &[f32], b: &[f32], rows: usize) -> Vec<f32> {
    let (ca, cb) = (a.len() / rows, b.len() / rows);
    let mut out = Vec::with_capacity(a.len() + b.len());
    for (ra, rb) in a.chunks_exact(ca).zip(b.chunks_exact(cb)) {
        out.extend_from_slice(ra);
        out.extend_from_slice(rb);
    }
    out
}

/// The inverse of [`concat_channels`], given the second part's width.
fn split_channels(joined: &[f32], rows: usize, second: usize) -> (Vec<f32>, Vec<f32>) {
    let width = joined.len() / rows;
    let first = width - second;
    let mut a = Vec::with_capacity(rows * first);
    let mut b = Vec::with_capacity(rows * second);
    for row in joined.chunks_exact(width) {
        a.extend_from_slice(&row[..first]);
        b.extend_from_slice(&row[first..]);
    }
    (a, b)
}

#[cfg(test)]
pub(crate) mod tests;
