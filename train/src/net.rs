//! The U-Net (ConditionalUnet1D, defined in [`crate::spec`]; the candle graph `unet` is the same network) on plain `f32`
//! buffers, with a hand-written backward pass: what training and sampling run. The parameters are
//! one flat vector in [`UnetConfig::param_specs`] order (torch layouts), activations are
//! channels-last `(B, L, C)` with the batch folded into the rows of every matrix product.
//!
//! The forward pass keeps what the backward pass needs (a [`Tape`]); the backward pass returns the
//! gradient of every parameter in the same flat layout. Checked against PyTorch's autograd
//! (`tests/unet_parity.rs`) and against candle's graph (`unet.rs`) below.

use rayon::prelude::*;

use crate::kernels::{
    add_bias, add_bias_grad, matmul, mish, mish_grad, product, samples_per_task, GroupNorm,
    GroupStats, Mat, Windows,
};
use crate::spec::{step_embedding_values, ParamLayout, Slot, UnetConfig};
use crate::{Error, Result};

/// A Linear layer with torch's `(outputs, inputs)` weight.
#[derive(Debug, Clone)]
struct Dense {
    weight: Slot,
    bias: Slot,
    inputs: usize,
    outputs: usize,
}

impl Dense {
    fn new(layout: &ParamLayout, name: &str, inputs: usize) -> Result<Dense> {
        let bias = layout.slot(&format!("{name}.bias"))?;
        let weight = layout.slot(&format!("{name}.weight"))?;
        if weight.len != inputs * bias.len {
            return Err(Error::Invalid(format!(
                "`{name}.weight` has {} values, expected {} x {inputs}",
                weight.len, bias.len
            )));
        }
        Ok(Dense {
            weight,
            bias,
            inputs,
            outputs: bias.len,
        })
    }

    fn weight<'a>(&self, p: &'a [f32]) -> Mat<'a> {
        Mat::new(self.weight.of(p), self.outputs, self.inputs)
    }

    /// `x W^T + b` for `rows` rows of `x`.
    fn forward(&self, p: &[f32], x: &[f32], rows: usize) -> Vec<f32> {
        let mut y = product(Mat::new(x, rows, self.inputs), self.weight(p).t());
        add_bias(&mut y, self.bias.of(p));
        y
    }

    /// Adds the weight and bias gradients for input `x` and output gradient `dy`; returns `dx`.
    fn backward(&self, p: &[f32], x: &[f32], dy: &[f32], rows: usize, g: &mut [f32]) -> Vec<f32> {
        let (dw, db) = Slot::pair_mut(g, self.weight, self.bias);
        matmul(
            dw,
            Mat::new(dy, rows, self.outputs).t(),
            Mat::new(x, rows, self.inputs),
            true,
        );
        add_bias_grad(db, dy);
        product(Mat::new(dy, rows, self.outputs), self.weight(p))
    }
}

/// A "same"-padded convolution, stride 1 or 2: im2col (tap-major), then one product with the
/// weight, which the flat layout keeps as `(C_out, K, C_in)` ([`ParamLayout`]).
#[derive(Debug, Clone)]
struct Conv {
    dense: Dense,
    channels: usize,
    kernel: usize,
    stride: usize,
}

impl Conv {
    fn new(
        layout: &ParamLayout,
        name: &str,
        channels: usize,
        kernel: usize,
        stride: usize,
    ) -> Result<Conv> {
        Ok(Conv {
            dense: Dense::new(layout, name, channels * kernel)?,
            channels,
            kernel,
            stride,
        })
    }

    fn windows(&self, batch: usize, len: usize) -> Windows {
        Windows {
            batch,
            len,
            channels: self.channels,
            kernel: self.kernel,
            pad: self.kernel / 2,
            stride: self.stride,
        }
    }

    /// The im2col windows of `x`, or None for a 1-wide kernel (whose windows are `x` itself).
    fn gather(&self, x: &[f32], batch: usize, len: usize) -> Option<Vec<f32>> {
        (self.kernel > 1).then(|| self.windows(batch, len).gather(x))
    }

    fn out_len(&self, len: usize) -> usize {
        len / self.stride
    }

    /// `(B, L, C_in)` to `(B, L / stride, C_out)`.
    fn forward(&self, p: &[f32], x: &[f32], batch: usize, len: usize) -> Vec<f32> {
        let cols = self.gather(x, batch, len);
        self.forward_cols(p, cols.as_deref().unwrap_or(x), batch, len)
    }

    /// [`Conv::forward`] from the input's windows (the input itself for a 1-wide kernel).
    fn forward_cols(&self, p: &[f32], cols: &[f32], batch: usize, len: usize) -> Vec<f32> {
        self.dense.forward(p, cols, batch * self.out_len(len))
    }

    /// Adds the parameters' gradients; returns the input's. `cols` are the input's windows, as
    /// [`Conv::forward_cols`] took them.
    fn backward(
        &self,
        p: &[f32],
        cols: &[f32],
        batch: usize,
        len: usize,
        dy: &[f32],
        g: &mut [f32],
    ) -> Vec<f32> {
        let dcols = self
            .dense
            .backward(p, cols, dy, batch * self.out_len(len), g);
        if self.kernel == 1 {
            dcols
        } else {
            self.windows(batch, len).scatter(&dcols)
        }
    }
}

/// GroupNorm (affine) followed by Mish.
#[derive(Debug, Clone)]
struct NormMish {
    gamma: Slot,
    beta: Slot,
    groups: usize,
}

impl NormMish {
    fn norm<'a>(&self, p: &'a [f32]) -> GroupNorm<'a> {
        GroupNorm {
            gamma: self.gamma.of(p),
            beta: self.beta.of(p),
            groups: self.groups,
        }
    }
}

/// Conv1dBlock: conv, GroupNorm, Mish.
#[derive(Debug, Clone)]
struct Block {
    conv: Conv,
    norm: NormMish,
}

/// What a [`Block`] keeps for its backward pass.
#[derive(Debug)]
struct BlockTape {
    input: Vec<f32>,
    /// The input's im2col windows (None for a 1-wide kernel: the input itself).
    cols: Option<Vec<f32>>,
    conv_out: Vec<f32>,
    stats: Vec<GroupStats>,
}

impl BlockTape {
    fn cols(&self) -> &[f32] {
        self.cols.as_deref().unwrap_or(&self.input)
    }
}

impl Block {
    fn new(
        layout: &ParamLayout,
        name: &str,
        channels: usize,
        kernel: usize,
        groups: usize,
    ) -> Result<Block> {
        Ok(Block {
            conv: Conv::new(layout, &format!("{name}.block.0"), channels, kernel, 1)?,
            norm: NormMish {
                gamma: layout.slot(&format!("{name}.block.1.weight"))?,
                beta: layout.slot(&format!("{name}.block.1.bias"))?,
                groups,
            },
        })
    }

    fn forward(
        &self,
        p: &[f32],
        input: Vec<f32>,
        batch: usize,
        len: usize,
    ) -> (Vec<f32>, BlockTape) {
        let cols = self.conv.gather(&input, batch, len);
        let conv_out = self
            .conv
            .forward_cols(p, cols.as_deref().unwrap_or(&input), batch, len);
        let (out, stats) = self.norm.norm(p).forward_mish(&conv_out, batch);
        (
            out,
            BlockTape {
                input,
                cols,
                conv_out,
                stats,
            },
        )
    }

    fn backward(
        &self,
        p: &[f32],
        tape: &BlockTape,
        dout: &[f32],
        batch: usize,
        len: usize,
        g: &mut [f32],
    ) -> Vec<f32> {
        let mut dgamma = vec![0.0; self.norm.gamma.len];
        let mut dbeta = vec![0.0; self.norm.beta.len];
        let dconv = self.norm.norm(p).backward_mish(
            &tape.conv_out,
            &tape.stats,
            dout,
            batch,
            &mut dgamma,
            &mut dbeta,
        );
        add_into(self.norm.gamma.of_mut(g), &dgamma);
        add_into(self.norm.beta.of_mut(g), &dbeta);
        self.conv.backward(p, tape.cols(), batch, len, &dconv, g)
    }
}

fn add_into(target: &mut [f32], values: &[f32]) {
    target.iter_mut().zip(values).for_each(|(t, v)| *t += v);
}

/// ConditionalResidualBlock1D: `block1(scale * block0(x) + bias) + residual(x)`, FiLM terms from
/// `Linear(Mish(cond))`.
#[derive(Debug, Clone)]
struct Residual {
    blocks: [Block; 2],
    film: Dense,
    residual: Option<Conv>,
    outputs: usize,
}

#[derive(Debug)]
struct ResidualTape {
    blocks: [BlockTape; 2],
    /// block0's output, before FiLM.
    first: Vec<f32>,
    /// `(B, 2 C)`: scale, then bias.
    film: Vec<f32>,
}

/// The sizes of one residual block.
#[derive(Debug, Clone, Copy)]
struct ResidualDims {
    inputs: usize,
    outputs: usize,
    /// Width of the global condition (step embedding + observation).
    cond: usize,
    kernel: usize,
    groups: usize,
}

impl Residual {
    fn new(layout: &ParamLayout, name: &str, dims: ResidualDims) -> Result<Residual> {
        let ResidualDims {
            inputs,
            outputs,
            cond,
            kernel,
            groups,
        } = dims;
        let residual = if layout.contains(&format!("{name}.residual_conv.weight")) {
            Some(Conv::new(
                layout,
                &format!("{name}.residual_conv"),
                inputs,
                1,
                1,
            )?)
        } else {
            None
        };
        Ok(Residual {
            blocks: [
                Block::new(layout, &format!("{name}.blocks.0"), inputs, kernel, groups)?,
                Block::new(layout, &format!("{name}.blocks.1"), outputs, kernel, groups)?,
            ],
            film: Dense::new(layout, &format!("{name}.cond_encoder.1"), cond)?,
            residual,
            outputs,
        })
    }

    fn forward(&self, pass: &Pass, x: Vec<f32>, len: usize) -> (Vec<f32>, ResidualTape) {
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
    fn backward(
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

/// diffusion_policy's Upsample1d, `ConvTranspose1d(C, C, 4, 2, 1)` (weight kept as `(C_in, 4, C_out)`), as its polyphase rewrite:
/// `y[2m] = x[m-1] W3 + x[m] W1`, `y[2m+1] = x[m] W2 + x[m+1] W0`, one product of the three-tap
/// windows with a `(3 C, 2 C)` block matrix.
#[derive(Debug, Clone)]
struct Upsample {
    weight: Slot,
    bias: Slot,
    channels: usize,
}

/// Row `tap * C + i`, column `phase * C + o` of the block matrix: which torch tap feeds it.
fn upsample_tap(tap: usize, phase: usize) -> Option<usize> {
    match (tap, phase) {
        (0, 0) => Some(3),
        (1, 0) => Some(1),
        (1, 1) => Some(2),
        (2, 1) => Some(0),
        _ => None,
    }
}

impl Upsample {
    fn windows(&self, batch: usize, len: usize) -> Windows {
        Windows {
            batch,
            len,
            channels: self.channels,
            kernel: 3,
            pad: 1,
            stride: 1,
        }
    }

    fn blocks(&self, p: &[f32]) -> Vec<f32> {
        let c = self.channels;
        let w = self.weight.of(p);
        let mut blocks = vec![0.0; 3 * c * 2 * c];
        for tap in 0..3 {
            for phase in 0..2 {
                let Some(k) = upsample_tap(tap, phase) else {
                    continue;
                };
                for i in 0..c {
                    blocks[(tap * c + i) * 2 * c + phase * c..][..c]
                        .copy_from_slice(&w[(i * 4 + k) * c..][..c]);
                }
            }
        }
        blocks
    }

    /// `(B, L, C)` to `(B, 2 L, C)`, with what the backward pass needs.
    fn forward(&self, p: &[f32], x: &[f32], batch: usize, len: usize) -> (Vec<f32>, UpsampleTape) {
        let c = self.channels;
        let tape = UpsampleTape {
            cols: self.windows(batch, len).gather(x),
            blocks: self.blocks(p),
        };
        let mut y = product(
            Mat::new(&tape.cols, batch * len, 3 * c),
            Mat::new(&tape.blocks, 3 * c, 2 * c),
        );
        add_bias(&mut y, self.bias.of(p));
        (y, tape)
    }

    fn backward(
        &self,
        tape: &UpsampleTape,
        batch: usize,
        len: usize,
        dy: &[f32],
        g: &mut [f32],
    ) -> Vec<f32> {
        let c = self.channels;
        let rows = batch * len;
        let dblocks = product(
            Mat::new(&tape.cols, rows, 3 * c).t(),
            Mat::new(dy, rows, 2 * c),
        );
        let dw = self.weight.of_mut(g);
        for tap in 0..3 {
            for phase in 0..2 {
                let Some(k) = upsample_tap(tap, phase) else {
                    continue;
                };
                for i in 0..c {
                    let row = &dblocks[(tap * c + i) * 2 * c + phase * c..][..c];
                    add_into(&mut dw[(i * 4 + k) * c..][..c], row);
                }
            }
        }
        add_bias_grad(self.bias.of_mut(g), dy);
        let dcols = product(
            Mat::new(dy, rows, 2 * c),
            Mat::new(&tape.blocks, 3 * c, 2 * c).t(),
        );
        self.windows(batch, len).scatter(&dcols)
    }
}

/// What [`Upsample::forward`] keeps: the input's three-tap windows and the block matrix.
#[derive(Debug)]
struct UpsampleTape {
    cols: Vec<f32>,
    blocks: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Level {
    blocks: [Residual; 2],
    resample: Resample,
}

/// What follows a level's two residual blocks.
#[derive(Debug, Clone)]
enum Resample {
    /// The deepest down level: nothing.
    Keep,
    /// Downsample1d: a stride-2 convolution.
    Down(Conv),
    /// Upsample1d: the transposed convolution.
    Up(Upsample),
}

/// The shared arguments of the residual blocks' passes.
struct Pass<'a> {
    p: &'a [f32],
    batch: usize,
    mish_cond: &'a [f32],
}

impl Level {
    /// The two residual blocks, then the resampling: the next input and the tape.
    fn forward(&self, pass: &Pass, x: Vec<f32>, len: usize) -> (Vec<f32>, LevelTape) {
        let (p, batch) = (pass.p, pass.batch);
        let (h, t0) = self.blocks[0].forward(pass, x, len);
        let (h, t1) = self.blocks[1].forward(pass, h, len);
        let (next, resample) = match &self.resample {
            Resample::Keep => (h.clone(), ResampleTape::Keep),
            Resample::Down(conv) => {
                let cols = conv.windows(batch, len).gather(&h);
                let next = conv.forward_cols(p, &cols, batch, len);
                (next, ResampleTape::Down { cols })
            }
            Resample::Up(upsample) => {
                let (next, tape) = upsample.forward(p, &h, batch, len);
                (next, ResampleTape::Up(tape))
            }
        };
        let tape = LevelTape {
            blocks: [t0, t1],
            output: h,
            resample,
            len,
        };
        (next, tape)
    }

    /// The length after resampling.
    fn next_len(&self, len: usize) -> usize {
        match &self.resample {
            Resample::Keep => len,
            Resample::Down(conv) => conv.out_len(len),
            Resample::Up(_) => 2 * len,
        }
    }

    /// The gradient of the level's input from that of its next input (`dnext`) and, where its
    /// output was also a skip connection, the skip's gradient.
    fn backward(
        &self,
        pass: &Pass,
        tape: &LevelTape,
        dnext: Vec<f32>,
        dskip: Option<&[f32]>,
        dmish_cond: &mut [f32],
        g: &mut [f32],
    ) -> Vec<f32> {
        let (p, batch, len) = (pass.p, pass.batch, tape.len);
        let mut dh = match (&self.resample, &tape.resample) {
            (Resample::Down(conv), ResampleTape::Down { cols }) => {
                conv.backward(p, cols, batch, len, &dnext, g)
            }
            (Resample::Up(upsample), ResampleTape::Up(up)) => {
                upsample.backward(up, batch, len, &dnext, g)
            }
            (Resample::Keep, ResampleTape::Keep) => dnext,
            _ => unreachable!("a level's tape comes from the same level's forward pass"),
        };
        if let Some(dskip) = dskip {
            add_into(&mut dh, dskip);
        }
        let dh = self.blocks[1].backward(pass, &tape.blocks[1], &dh, len, dmish_cond, g);
        self.blocks[0].backward(pass, &tape.blocks[0], &dh, len, dmish_cond, g)
    }
}

#[derive(Debug)]
struct LevelTape {
    blocks: [ResidualTape; 2],
    /// The level's output before down- or upsampling.
    output: Vec<f32>,
    resample: ResampleTape,
    len: usize,
}

/// What a level's resampling keeps, as [`Resample`].
#[derive(Debug)]
enum ResampleTape {
    Keep,
    /// The windows of the stride-2 convolution.
    Down {
        cols: Vec<f32>,
    },
    Up(UpsampleTape),
}

/// The inputs of one forward pass.
#[derive(Debug, Clone, Copy)]
pub struct NetInput<'a> {
    /// `(B, horizon, input_dim)` noisy chunks.
    pub sample: &'a [f32],
    /// The diffusion step of each row.
    pub timesteps: &'a [f32],
    /// `(B, global_cond_dim)` stacked observations.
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
    /// The network of `config`.
    pub fn new(config: &UnetConfig) -> Result<Network> {
        let layout = ParamLayout::new(config.param_specs());
        let (k, g) = (config.kernel_size, config.groups);
        let d = config.step_embed_dim;
        let cond = d + config.global_cond_dim;
        let dims: Vec<usize> = std::iter::once(config.input_dim)
            .chain(config.down_dims.iter().copied())
            .collect();
        let levels = config.down_dims.len();
        let l = &layout;
        let residual = |name: String, inputs: usize, outputs: usize| {
            let dims = ResidualDims {
                inputs,
                outputs,
                cond,
                kernel: k,
                groups: g,
            };
            Residual::new(l, &name, dims)
        };
        let mut down = Vec::with_capacity(levels);
        for (i, pair) in dims.windows(2).enumerate() {
            let name = format!("down_modules.{i}");
            down.push(Level {
                blocks: [
                    residual(format!("{name}.0"), pair[0], pair[1])?,
                    residual(format!("{name}.1"), pair[1], pair[1])?,
                ],
                resample: if i + 1 < levels {
                    Resample::Down(Conv::new(l, &format!("{name}.2.conv"), pair[1], 3, 2)?)
                } else {
                    Resample::Keep
                },
            });
        }
        let mid_dim = config.down_dims[levels - 1];
        let mut up = Vec::with_capacity(levels - 1);
        for (i, pair) in dims[1..].windows(2).rev().enumerate() {
            let (inner, outer) = (pair[0], pair[1]);
            let name = format!("up_modules.{i}");
            up.push(Level {
                blocks: [
                    residual(format!("{name}.0"), 2 * outer, inner)?,
                    residual(format!("{name}.1"), inner, inner)?,
                ],
                resample: Resample::Up(Upsample {
                    weight: l.slot(&format!("{name}.2.conv.weight"))?,
                    bias: l.slot(&format!("{name}.2.conv.bias"))?,
                    channels: inner,
                }),
            });
        }
        let start = config.down_dims[0];
        Ok(Network {
            config: config.clone(),
            step_encoder: [
                Dense::new(l, "diffusion_step_encoder.1", d)?,
                Dense::new(l, "diffusion_step_encoder.3", 4 * d)?,
            ],
            down,
            mid: [
                residual("mid_modules.0".into(), mid_dim, mid_dim)?,
                residual("mid_modules.1".into(), mid_dim, mid_dim)?,
            ],
            up,
            final_block: Block::new(l, "final_conv.0", start, k, g)?,
            final_conv: Conv::new(l, "final_conv.1", start, 1, 1)?,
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

    fn check(&self, params: &[f32], input: &NetInput) -> Result<usize> {
        let (d, width) = (self.config.input_dim, self.config.global_cond_dim);
        let n = input.timesteps.len();
        if params.len() != self.layout.total() {
            return Err(Error::Invalid(format!(
                "U-Net: {} parameter values, the model has {}",
                params.len(),
                self.layout.total()
            )));
        }
        if input.sample.len() != n * input.horizon * d || input.global_cond.len() != n * width {
            return Err(Error::Invalid(format!(
                "U-Net input: {} sample values and {} condition values for {n} samples of {} x {d} with {width} condition values",
                input.sample.len(),
                input.global_cond.len(),
                input.horizon
            )));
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
        let width = self.config.global_cond_dim;
        let mut cond = Vec::with_capacity(batch * (d + width));
        for row in 0..batch {
            cond.extend_from_slice(&step[row * d..(row + 1) * d]);
            cond.extend_from_slice(&input.global_cond[row * width..(row + 1) * width]);
        }
        let mish_cond: Vec<f32> = cond.iter().map(|v| mish(*v)).collect();
        let pass = Pass {
            p,
            batch,
            mish_cond: &mish_cond,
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
        on_worker(|| self.backward_on_worker(params, tape, dout))
    }

    fn backward_on_worker(&self, params: &[f32], tape: &Tape, dout: &[f32]) -> Result<Vec<f32>> {
        let p = params;
        let batch = tape.batch;
        let horizon = tape.horizon;
        if dout.len() != batch * horizon * self.config.input_dim || p.len() != self.layout.total() {
            return Err(Error::Invalid(format!(
                "U-Net backward: {} output gradients for {batch} samples of {horizon} x {}",
                dout.len(),
                self.config.input_dim
            )));
        }
        let mut g = vec![0.0; self.layout.total()];
        let mc = &tape.mish_cond;
        let mut dmc = vec![0.0; mc.len()];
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
        };
        // Up path in reverse: each level's input was [x, skip] along the channels. Up level j's
        // skip was down level `levels - 1 - j`'s output.
        let levels = self.down.len();
        let mut dskips: Vec<Option<Vec<f32>>> = (0..levels).map(|_| None).collect();
        for (j, (level, lt)) in self.up.iter().zip(&tape.up).enumerate().rev() {
            let djoined = level.backward(&pass, lt, dx, None, &mut dmc, &mut g);
            let skip_width = level.blocks[0].blocks[0].conv.channels / 2;
            let (d_x, d_skip) = split_channels(&djoined, batch * lt.len, skip_width);
            dx = d_x;
            dskips[levels - 1 - j] = Some(d_skip);
        }
        let mid_len = tape.down.last().map_or(horizon, |l| l.len);
        for (block, bt) in self.mid.iter().zip(&tape.mid).rev() {
            dx = block.backward(&pass, bt, &dx, mid_len, &mut dmc, &mut g);
        }
        for ((level, lt), dskip) in self.down.iter().zip(&tape.down).zip(&dskips).rev() {
            dx = level.backward(&pass, lt, dx, dskip.as_deref(), &mut dmc, &mut g);
        }
        // The condition: Mish(cat(step encoder(embedding), global_cond)); only the step part has
        // parameters behind it.
        let d = self.config.step_embed_dim;
        let cond_width = d + self.config.global_cond_dim;
        let mut dstep = Vec::with_capacity(batch * d);
        for (dr, cr) in dmc
            .chunks_exact(cond_width)
            .zip(tape.cond.chunks_exact(cond_width))
        {
            dstep.extend(dr[..d].iter().zip(&cr[..d]).map(|(g, c)| g * mish_grad(*c)));
        }
        let dactivated = self.step_encoder[1].backward(p, &tape.activated, &dstep, batch, &mut g);
        let dhidden: Vec<f32> = dactivated
            .iter()
            .zip(&tape.hidden)
            .map(|(g, h)| g * mish_grad(*h))
            .collect();
        self.step_encoder[0].backward(p, &tape.embedding, &dhidden, batch, &mut g);
        Ok(g)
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
mod tests {
    use candle_core::{Device, Tensor};
    use dpdata_schemas::rng::Rng;

    use super::*;
    use crate::spec::Preset;
    use crate::unet::Unet;
    use crate::weights::Weights;

    /// Random weights (GroupNorm affines jittered away from 1 and 0) and inputs for `n` samples.
    fn case(preset: Preset, n: usize) -> (UnetConfig, Weights, Vec<f32>, Vec<f32>, Vec<f32>) {
        let config = preset.config(2, 40);
        let weights = Weights::init(&config.param_specs(), 7).expect("init");
        let mut rng = Rng::new(3);
        let weights = Weights::from_map(
            weights
                .iter()
                .map(|(name, t)| {
                    let jitter: Vec<f32> = (0..t.elem_count())
                        .map(|_| 0.1 * rng.range(-1.0, 1.0) as f32)
                        .collect();
                    let jitter = Tensor::from_vec(jitter, t.shape(), &Device::Cpu).expect("jitter");
                    (name.clone(), (t + jitter).expect("add"))
                })
                .collect(),
        );
        let sample = (0..n * 16 * 2)
            .map(|_| rng.range(-2.0, 2.0) as f32)
            .collect();
        let cond = (0..n * 40).map(|_| rng.range(-1.0, 1.0) as f32).collect();
        let steps = (0..n).map(|i| (i * 37 % 100) as f32).collect();
        (config, weights, sample, steps, cond)
    }

    fn relative_l2(actual: &[f32], expected: &[f32]) -> f64 {
        let diff: f64 = actual
            .iter()
            .zip(expected)
            .map(|(a, b)| f64::from(a - b).powi(2))
            .sum();
        let norm: f64 = expected.iter().map(|b| f64::from(*b).powi(2)).sum();
        (diff / norm.max(1e-30)).sqrt()
    }

    /// The loss `sum(out * probe)` through both implementations: the outputs and every
    /// parameter's gradient agree (the `small` preset at batch 3 covers wider layers and batch
    /// reductions than the tiny goldens).
    #[test]
    fn gradients_match_the_candle_graph() {
        let (config, weights, sample, steps, cond) = case(Preset::Small, 3);
        let network = Network::new(&config).expect("network");
        let params = weights.flatten(network.layout()).expect("flat");
        let input = NetInput {
            sample: &sample,
            timesteps: &steps,
            global_cond: &cond,
            horizon: 16,
        };
        let (out, tape) = network.forward(&params, &input).expect("forward");
        let probe: Vec<f32> = (0..out.len())
            .map(|i| ((i * 7) % 11) as f32 / 11.0 - 0.5)
            .collect();
        let grads = network.backward(&params, &tape, &probe).expect("backward");

        let (bound, vars) = weights.to_vars().expect("vars");
        let unet = Unet::new(&config, &bound).expect("unet");
        let candle_out = unet
            .forward(
                &Tensor::from_slice(&sample, (3, 16, 2), &Device::Cpu).expect("x"),
                &steps,
                &Tensor::from_slice(&cond, (3, 40), &Device::Cpu).expect("c"),
            )
            .expect("candle forward");
        let probe_t = Tensor::from_slice(&probe, (3, 16, 2), &Device::Cpu).expect("probe");
        let loss = (&candle_out * &probe_t)
            .and_then(|t| t.sum_all())
            .expect("loss");
        let candle_grads = loss.backward().expect("backward");
        let candle_out = candle_out
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .expect("v");
        assert!(relative_l2(&out, &candle_out) < 1e-5);
        let ours = Weights::from_flat(network.layout(), &grads, "").expect("unpack");
        let mut checked = 0;
        for (name, var) in &vars {
            let expected = candle_grads
                .get(var.as_tensor())
                .and_then(|t| t.flatten_all().ok())
                .and_then(|t| t.to_vec1::<f32>().ok())
                .expect("candle gradient");
            let ours = ours
                .get(name)
                .and_then(|t| Ok(t.flatten_all()?.to_vec1::<f32>()?))
                .expect("ours");
            let scale = expected.iter().fold(0f32, |m, v| m.max(v.abs()));
            if scale < 1e-6 {
                assert!(ours.iter().all(|v| v.abs() < 1e-5), "{name} should be ~0");
                continue;
            }
            let error = relative_l2(&ours, &expected);
            assert!(error < 1e-4, "gradient of {name}: relative L2 {error}");
            checked += 1;
        }
        assert!(
            checked > vars.len() * 3 / 4,
            "{checked} of {} checked",
            vars.len()
        );
    }

    /// The same pass on one thread and on two gives bit-identical outputs and gradients, at a batch
    /// where both kinds of parallel work split: the per-sample loops run in several tasks, and the
    /// large products are cut into parts.
    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let batch = 256;
        let (config, weights, sample, steps, cond) = case(Preset::Small, batch);
        // The first level: 16 steps of `c` channels per sample, its second conv a product of
        // (batch * 16) x (c * kernel) by (c * kernel) x c.
        let c = config.down_dims[0];
        assert!(
            batch > crate::kernels::samples_per_task(16 * c),
            "the first level's per-sample loops fit one task"
        );
        assert!(
            batch * 16 * c * config.kernel_size * c >= 2 * crate::kernels::PART_WORK,
            "the first level's products are not cut"
        );
        let network = Network::new(&config).expect("network");
        let params = weights.flatten(network.layout()).expect("flat");
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| {
                let input = NetInput {
                    sample: &sample,
                    timesteps: &steps,
                    global_cond: &cond,
                    horizon: 16,
                };
                let (out, tape) = network.forward(&params, &input).expect("forward");
                let grads = network.backward(&params, &tape, &out).expect("backward");
                (out, grads)
            })
        };
        let (out1, grads1) = run(1);
        let (out2, grads2) = run(2);
        assert_eq!(out1, out2);
        assert_eq!(grads1, grads2);
    }

    #[test]
    fn bad_sizes_are_errors_that_say_what_is_wrong() {
        let config = Preset::Tiny.config(2, 40);
        let network = Network::new(&config).expect("network");
        let params = vec![0.0; network.layout().total()];
        let input = NetInput {
            sample: &[0.0; 31],
            timesteps: &[0.0],
            global_cond: &[0.0; 40],
            horizon: 16,
        };
        let err = network.forward(&params, &input).expect_err("short sample");
        assert!(err.to_string().contains("31 sample values"), "{err}");
        let input = NetInput {
            sample: &[0.0; 32],
            ..input
        };
        let err = network
            .forward(&params[1..], &input)
            .expect_err("short params");
        assert!(err.to_string().contains("parameter values"), "{err}");
    }
}
