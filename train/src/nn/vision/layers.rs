//! The encoder's layers on plain channels-last buffers, each with its backward pass: the 2-D
//! convolution (im2col, then one product), GroupNorm with its activation, the max pool and the
//! spatial softmax.

use rayon::prelude::*;

use super::spec::{ActivationSpec, BasicBlockSpec, Conv2dSpec, ConvNormSpec};
use crate::backend::activation::{Identity, Mish, Relu};
use crate::backend::bias::{add_bias, add_bias_grad, add_into};
use crate::backend::group_norm::{GroupNorm, GroupStats};
use crate::backend::im2col_2d::Windows2d;
use crate::backend::matmul::{matmul_deep, product, Mat};
use crate::backend::samples_per_task;
use crate::error::Result;
use crate::nn::spec::{ParamLayout, Slot};

/// The size of a batch of feature maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Maps {
    pub(crate) batch: usize,
    pub(crate) height: usize,
    pub(crate) width: usize,
    pub(crate) channels: usize,
}

impl Maps {
    /// Positions per frame.
    pub(crate) fn positions(&self) -> usize {
        self.height * self.width
    }

    /// Values in the whole batch.
    pub(crate) fn len(&self) -> usize {
        self.batch * self.positions() * self.channels
    }

    fn windows(&self, kernel: usize, stride: usize, pad: usize) -> Windows2d {
        Windows2d {
            batch: self.batch,
            height: self.height,
            width: self.width,
            channels: self.channels,
            kernel,
            stride,
            pad,
        }
    }
}

/// A 2-D convolution: weight packed `(C_out, K, K, C_in)`, optional bias.
#[derive(Debug, Clone)]
pub(crate) struct Conv2d {
    weight: Slot,
    bias: Option<Slot>,
    inputs: usize,
    outputs: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
}

impl Conv2d {
    pub(crate) fn new(layout: &ParamLayout, spec: &Conv2dSpec) -> Result<Conv2d> {
        Ok(Conv2d {
            weight: layout.slot(&spec.weight.name)?,
            bias: spec
                .bias
                .as_ref()
                .map(|b| layout.slot(&b.name))
                .transpose()?,
            inputs: spec.inputs,
            outputs: spec.outputs,
            kernel: spec.kernel,
            stride: spec.stride,
            pad: spec.pad,
        })
    }

    fn windows(&self, input: Maps) -> Windows2d {
        input.windows(self.kernel, self.stride, self.pad)
    }

    /// The output's size for an input of `input`.
    pub(crate) fn out_maps(&self, input: Maps) -> Maps {
        let w = self.windows(input);
        Maps {
            batch: input.batch,
            height: w.out_height(),
            width: w.out_width(),
            channels: self.outputs,
        }
    }

    /// The most values one of its buffers (windows, output) holds for `input`, and the output's
    /// size.
    pub(crate) fn largest_buffer(&self, input: Maps) -> (usize, Maps) {
        let out = self.out_maps(input);
        let windows = self.windows(input);
        let cols = if windows.is_identity() {
            0
        } else {
            out.batch * out.positions() * self.kernel * self.kernel * self.inputs
        };
        (cols.max(out.len()), out)
    }

    fn weight<'a>(&self, p: &'a [f32]) -> Mat<'a> {
        Mat::new(
            self.weight.of(p),
            self.outputs,
            self.kernel * self.kernel * self.inputs,
        )
    }

    /// The input's windows, or None where they are the input itself.
    pub(crate) fn gather(&self, x: &[f32], input: Maps) -> Option<Vec<f32>> {
        let w = self.windows(input);
        (!w.is_identity()).then(|| w.gather(x))
    }

    /// The convolution of the input whose windows are `cols` ([`Conv2d::gather`], or the input).
    pub(crate) fn forward_cols(&self, p: &[f32], cols: &[f32], input: Maps) -> Vec<f32> {
        let rows = self.out_maps(input).batch * self.out_maps(input).positions();
        let width = self.kernel * self.kernel * self.inputs;
        let mut y = product(Mat::new(cols, rows, width), self.weight(p).t());
        if let Some(bias) = self.bias {
            add_bias(&mut y, bias.of(p));
        }
        y
    }

    /// Adds the parameters' gradients for output gradient `dy`; returns the input's if
    /// `input_gradient` (the frames' is never needed).
    pub(crate) fn backward(
        &self,
        p: &[f32],
        cols: &[f32],
        input: Maps,
        dy: &[f32],
        g: &mut [f32],
        input_gradient: bool,
    ) -> Option<Vec<f32>> {
        let out = self.out_maps(input);
        let rows = out.batch * out.positions();
        let width = self.kernel * self.kernel * self.inputs;
        matmul_deep(
            self.weight.of_mut(g),
            Mat::new(dy, rows, self.outputs).t(),
            Mat::new(cols, rows, width),
            true,
        );
        if let Some(bias) = self.bias {
            add_bias_grad(bias.of_mut(g), dy);
        }
        if !input_gradient {
            return None;
        }
        let dcols = product(Mat::new(dy, rows, self.outputs), self.weight(p));
        let w = self.windows(input);
        Some(if w.is_identity() {
            dcols
        } else {
            w.scatter(&dcols)
        })
    }
}

/// A convolution, its GroupNorm and activation.
#[derive(Debug, Clone)]
pub(crate) struct ConvNorm {
    pub(crate) conv: Conv2d,
    gamma: Slot,
    beta: Slot,
    groups: usize,
    activation: ActivationSpec,
}

/// What a [`ConvNorm`] keeps for its backward pass.
#[derive(Debug)]
pub(crate) struct ConvNormTape {
    input: Maps,
    /// The input's windows (None where they are the input itself, which the caller keeps).
    cols: Option<Vec<f32>>,
    conv_out: Vec<f32>,
    stats: Vec<GroupStats>,
}

impl ConvNorm {
    pub(crate) fn new(layout: &ParamLayout, spec: &ConvNormSpec) -> Result<ConvNorm> {
        Ok(ConvNorm {
            conv: Conv2d::new(layout, &spec.conv)?,
            gamma: layout.slot(&spec.norm.weight.name)?,
            beta: layout.slot(&spec.norm.bias.name)?,
            groups: spec.norm.groups,
            activation: spec.activation,
        })
    }

    /// [`Conv2d::largest_buffer`] (the norm's output is the convolution's size).
    pub(crate) fn largest_buffer(&self, input: Maps) -> (usize, Maps) {
        self.conv.largest_buffer(input)
    }

    fn norm<'a>(&self, p: &'a [f32]) -> GroupNorm<'a> {
        GroupNorm {
            gamma: self.gamma.of(p),
            beta: self.beta.of(p),
            groups: self.groups,
        }
    }

    /// The output, its size and the tape.
    pub(crate) fn forward(
        &self,
        p: &[f32],
        x: &[f32],
        input: Maps,
    ) -> (Vec<f32>, Maps, ConvNormTape) {
        let cols = self.conv.gather(x, input);
        let conv_out = self
            .conv
            .forward_cols(p, cols.as_deref().unwrap_or(x), input);
        let norm = self.norm(p);
        let (out, stats) = match self.activation {
            ActivationSpec::Mish => norm.forward::<Mish>(&conv_out, input.batch),
            ActivationSpec::Relu => norm.forward::<Relu>(&conv_out, input.batch),
            ActivationSpec::Identity => norm.forward::<Identity>(&conv_out, input.batch),
        };
        let tape = ConvNormTape {
            input,
            cols,
            conv_out,
            stats,
        };
        (out, self.conv.out_maps(input), tape)
    }

    /// Adds the parameters' gradients; returns the input's if `input_gradient`. `x` is the input
    /// the forward pass took.
    pub(crate) fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        tape: &ConvNormTape,
        dout: &[f32],
        g: &mut [f32],
        input_gradient: bool,
    ) -> Option<Vec<f32>> {
        let (mut dgamma, mut dbeta) = (vec![0.0; self.gamma.len], vec![0.0; self.beta.len]);
        let norm = self.norm(p);
        let (y, stats, batch) = (&tape.conv_out, &tape.stats, tape.input.batch);
        let (dg, db) = (&mut dgamma, &mut dbeta);
        let dconv = match self.activation {
            ActivationSpec::Mish => norm.backward::<Mish>(y, stats, dout, batch, dg, db),
            ActivationSpec::Relu => norm.backward::<Relu>(y, stats, dout, batch, dg, db),
            ActivationSpec::Identity => norm.backward::<Identity>(y, stats, dout, batch, dg, db),
        };
        add_into(self.gamma.of_mut(g), &dgamma);
        add_into(self.beta.of_mut(g), &dbeta);
        let cols = tape.cols.as_deref().unwrap_or(x);
        self.conv
            .backward(p, cols, tape.input, &dconv, g, input_gradient)
    }
}

/// ResNet's BasicBlock: two [`ConvNorm`]s (ReLU, then none), the shortcut (the input, or a strided
/// 1x1 [`ConvNorm`]), summed, then ReLU.
#[derive(Debug, Clone)]
pub(crate) struct BasicBlock {
    first: ConvNorm,
    second: ConvNorm,
    downsample: Option<ConvNorm>,
}

/// What a [`BasicBlock`] keeps for its backward pass.
#[derive(Debug)]
pub(crate) struct BasicTape {
    first: ConvNormTape,
    /// The first half's output: the second convolution's input.
    hidden: Vec<f32>,
    second: ConvNormTape,
    downsample: Option<ConvNormTape>,
}

impl BasicBlock {
    pub(crate) fn new(layout: &ParamLayout, spec: &BasicBlockSpec) -> Result<BasicBlock> {
        Ok(BasicBlock {
            first: ConvNorm::new(layout, &spec.first)?,
            second: ConvNorm::new(layout, &spec.second)?,
            downsample: spec
                .downsample
                .as_ref()
                .map(|d| ConvNorm::new(layout, d))
                .transpose()?,
        })
    }

    /// The most values one of its buffers holds for `input`, and the output's size.
    pub(crate) fn largest_buffer(&self, input: Maps) -> (usize, Maps) {
        let (first, hidden) = self.first.largest_buffer(input);
        let (second, out) = self.second.largest_buffer(hidden);
        let shortcut = self
            .downsample
            .as_ref()
            .map_or(0, |d| d.largest_buffer(input).0);
        (first.max(second).max(shortcut), out)
    }

    /// The output, its size and the tape.
    pub(crate) fn forward(&self, p: &[f32], x: &[f32], input: Maps) -> (Vec<f32>, Maps, BasicTape) {
        let (hidden, hidden_maps, first) = self.first.forward(p, x, input);
        let (mut output, maps, second) = self.second.forward(p, &hidden, hidden_maps);
        let downsample = match &self.downsample {
            Some(shortcut) => {
                let (s, _, tape) = shortcut.forward(p, x, input);
                add_relu(&mut output, &s);
                Some(tape)
            }
            None => {
                add_relu(&mut output, x);
                None
            }
        };
        let tape = BasicTape {
            first,
            hidden,
            second,
            downsample,
        };
        (output, maps, tape)
    }

    /// Adds the parameters' gradients; returns the input's. `x` and `output` are the input and
    /// the output of the forward pass (the output is the next stage's input, kept there).
    pub(crate) fn backward(
        &self,
        p: &[f32],
        (x, output): (&[f32], &[f32]),
        tape: &BasicTape,
        dout: &[f32],
        g: &mut [f32],
    ) -> Vec<f32> {
        const INPUT: &str = "asked for the input's gradient";
        let dsum = add_relu_grad(output, dout);
        let dhidden = self
            .second
            .backward(p, &tape.hidden, &tape.second, &dsum, g, true)
            .expect(INPUT);
        let mut dx = self
            .first
            .backward(p, x, &tape.first, &dhidden, g, true)
            .expect(INPUT);
        match (&self.downsample, &tape.downsample) {
            (Some(shortcut), Some(t)) => {
                let dshort = shortcut.backward(p, x, t, &dsum, g, true).expect(INPUT);
                add_into(&mut dx, &dshort);
            }
            _ => add_into(&mut dx, &dsum),
        }
        dx
    }
}

/// A max pool whose padding never wins (torch's `MaxPool2d`): the first largest value of each
/// window, in row-major order, takes the gradient.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MaxPool {
    pub(crate) kernel: usize,
    pub(crate) stride: usize,
    pub(crate) pad: usize,
}

impl MaxPool {
    /// The pooled maps' size.
    pub(crate) fn out_maps(&self, input: Maps) -> Maps {
        let w = input.windows(self.kernel, self.stride, self.pad);
        Maps {
            height: w.out_height(),
            width: w.out_width(),
            ..input
        }
    }

    /// The pooled maps, their size, and for every output value the input position it took.
    pub(crate) fn forward(&self, x: &[f32], input: Maps) -> (Vec<f32>, Maps, Vec<u32>) {
        let w = input.windows(self.kernel, self.stride, self.pad);
        let out = self.out_maps(input);
        let c = input.channels;
        let (frame_in, frame_out) = (input.positions() * c, out.positions() * c);
        let mut y = vec![0.0; out.len()];
        let mut taken = vec![0u32; out.len()];
        y.par_chunks_mut(frame_out.max(1))
            .zip(taken.par_chunks_mut(frame_out.max(1)))
            .with_min_len(samples_per_task(frame_out))
            .enumerate()
            .for_each(|(b, (yb, tb))| {
                let xb = &x[b * frame_in..(b + 1) * frame_in];
                for o in 0..out.positions() {
                    let at = (o / out.width, o % out.width);
                    let (ys, ts) = (&mut yb[o * c..(o + 1) * c], &mut tb[o * c..(o + 1) * c]);
                    ys.fill(f32::NEG_INFINITY);
                    for kh in 0..self.kernel {
                        for kw in 0..self.kernel {
                            let Some(src) = w.tap(at, (kh, kw)) else {
                                continue;
                            };
                            for ch in 0..c {
                                let v = xb[src * c + ch];
                                if v > ys[ch] || v.is_nan() {
                                    ys[ch] = v;
                                    ts[ch] = (src * c + ch) as u32;
                                }
                            }
                        }
                    }
                }
            });
        (y, out, taken)
    }

    /// The input's gradient: each output's gradient to the value it took.
    pub(crate) fn backward(&self, taken: &[u32], input: Maps, dy: &[f32]) -> Vec<f32> {
        let frame_in = input.positions() * input.channels;
        let frame_out = dy.len() / input.batch.max(1);
        let mut dx = vec![0.0; input.len()];
        dx.par_chunks_mut(frame_in.max(1))
            .with_min_len(samples_per_task(frame_in))
            .enumerate()
            .for_each(|(b, dxb)| {
                let range = b * frame_out..(b + 1) * frame_out;
                for (d, t) in dy[range.clone()].iter().zip(&taken[range]) {
                    dxb[*t as usize] += d;
                }
            });
        dx
    }
}

/// robomimic's `SpatialSoftmax` after its keypoint convolution (temperature 1, no noise): per
/// frame and keypoint map, the softmax over the positions, and the expected `(x, y)` under it,
/// with `x` from -1 (left column) to 1 (right) and `y` from -1 (top row) to 1 (bottom). The output
/// is `(B, 2 K)`, each keypoint's x then y.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SpatialSoftmax;

impl SpatialSoftmax {
    /// `(x, y)` of every position, row-major.
    fn grid(maps: Maps) -> Vec<(f32, f32)> {
        let coordinate = |i: usize, n: usize| {
            if n > 1 {
                (-1.0 + 2.0 * i as f64 / (n - 1) as f64) as f32
            } else {
                -1.0
            }
        };
        (0..maps.positions())
            .map(|o| {
                let (row, col) = (o / maps.width, o % maps.width);
                (coordinate(col, maps.width), coordinate(row, maps.height))
            })
            .collect()
    }

    /// The keypoints, and the attention (`(B, positions, K)`) the backward pass needs.
    pub(crate) fn forward(&self, logits: &[f32], maps: Maps) -> (Vec<f32>, Vec<f32>) {
        let (k, n) = (maps.channels, maps.positions());
        let grid = Self::grid(maps);
        let mut attention = vec![0.0; logits.len()];
        let mut points = vec![0.0; maps.batch * 2 * k];
        attention
            .par_chunks_mut((n * k).max(1))
            .zip(points.par_chunks_mut(2 * k))
            .enumerate()
            .for_each(|(b, (ab, pb))| {
                let lb = &logits[b * n * k..(b + 1) * n * k];
                for ch in 0..k {
                    let max = (0..n)
                        .map(|i| lb[i * k + ch])
                        .fold(f32::NEG_INFINITY, f32::max);
                    let mut total = 0f64;
                    for i in 0..n {
                        let e = (lb[i * k + ch] - max).exp();
                        ab[i * k + ch] = e;
                        total += f64::from(e);
                    }
                    let (mut x, mut y) = (0f64, 0f64);
                    for (i, (px, py)) in grid.iter().enumerate() {
                        let a = (f64::from(ab[i * k + ch]) / total) as f32;
                        ab[i * k + ch] = a;
                        x += f64::from(a * px);
                        y += f64::from(a * py);
                    }
                    pb[2 * ch] = x as f32;
                    pb[2 * ch + 1] = y as f32;
                }
            });
        (points, attention)
    }

    /// The logits' gradient: `a_i ((x_i - E x) dx + (y_i - E y) dy)` per keypoint.
    pub(crate) fn backward(
        &self,
        attention: &[f32],
        points: &[f32],
        maps: Maps,
        dpoints: &[f32],
    ) -> Vec<f32> {
        let (k, n) = (maps.channels, maps.positions());
        let grid = Self::grid(maps);
        let mut dlogits = vec![0.0; attention.len()];
        dlogits
            .par_chunks_mut((n * k).max(1))
            .enumerate()
            .for_each(|(b, db)| {
                let ab = &attention[b * n * k..(b + 1) * n * k];
                let (pb, dpb) = (
                    &points[b * 2 * k..(b + 1) * 2 * k],
                    &dpoints[b * 2 * k..(b + 1) * 2 * k],
                );
                for (i, (px, py)) in grid.iter().enumerate() {
                    for ch in 0..k {
                        let (ex, ey) = (pb[2 * ch], pb[2 * ch + 1]);
                        let (dx, dy) = (dpb[2 * ch], dpb[2 * ch + 1]);
                        db[i * k + ch] = ab[i * k + ch] * ((px - ex) * dx + (py - ey) * dy);
                    }
                }
            });
        dlogits
    }
}

/// ReLU of `x + shortcut` in place (a residual block's end).
fn add_relu(x: &mut [f32], shortcut: &[f32]) {
    x.iter_mut()
        .zip(shortcut)
        .for_each(|(v, s)| *v = (*v + s).max(0.0));
}

/// The gradient through [`add_relu`], given its output.
fn add_relu_grad(out: &[f32], dout: &[f32]) -> Vec<f32> {
    out.iter()
        .zip(dout)
        .map(|(o, d)| if *o > 0.0 { *d } else { 0.0 })
        .collect()
}
