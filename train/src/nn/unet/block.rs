//! The "same"-padded convolution (im2col, then one product), GroupNorm + Mish, and Conv1dBlock (the three
//! in a row).

use super::dense::Dense;
use crate::backend::activation::Mish;
use crate::backend::bias::add_into;
use crate::backend::group_norm::{GroupNorm, GroupStats};
use crate::backend::im2col::Windows;
use crate::error::Result;
use crate::nn::spec::{ConvBlockSpec, ConvSpec, ParamLayout, Slot};

/// A "same"-padded convolution, stride 1 or 2: im2col (tap-major), then one product with the
/// weight, which the flat layout keeps as `(C_out, K, C_in)` ([`ParamLayout`]).
#[derive(Debug, Clone)]
pub(super) struct Conv {
    pub(super) dense: Dense,
    pub(super) channels: usize,
    pub(super) kernel: usize,
    pub(super) stride: usize,
}

impl Conv {
    pub(super) fn new(layout: &ParamLayout, spec: &ConvSpec) -> Result<Conv> {
        let params = [&spec.weight, &spec.bias];
        Ok(Conv {
            dense: Dense::of(layout, params, spec.inputs * spec.kernel, spec.outputs)?,
            channels: spec.inputs,
            kernel: spec.kernel,
            stride: spec.stride,
        })
    }

    pub(super) fn windows(&self, batch: usize, len: usize) -> Windows {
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
    pub(super) fn gather(&self, x: &[f32], batch: usize, len: usize) -> Option<Vec<f32>> {
        (self.kernel > 1).then(|| self.windows(batch, len).gather(x))
    }

    pub(super) fn out_len(&self, len: usize) -> usize {
        len / self.stride
    }

    /// `(B, L, C_in)` to `(B, L / stride, C_out)`.
    pub(super) fn forward(&self, p: &[f32], x: &[f32], batch: usize, len: usize) -> Vec<f32> {
        let cols = self.gather(x, batch, len);
        self.forward_cols(p, cols.as_deref().unwrap_or(x), batch, len)
    }

    /// [`Conv::forward`] from the input's windows (the input itself for a 1-wide kernel).
    pub(super) fn forward_cols(
        &self,
        p: &[f32],
        cols: &[f32],
        batch: usize,
        len: usize,
    ) -> Vec<f32> {
        self.dense.forward(p, cols, batch * self.out_len(len))
    }

    /// Adds the parameters' gradients; returns the input's. `cols` are the input's windows, as
    /// [`Conv::forward_cols`] took them.
    pub(super) fn backward(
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
pub(super) struct NormMish {
    pub(super) gamma: Slot,
    pub(super) beta: Slot,
    pub(super) groups: usize,
}

impl NormMish {
    pub(super) fn norm<'a>(&self, p: &'a [f32]) -> GroupNorm<'a> {
        GroupNorm {
            gamma: self.gamma.of(p),
            beta: self.beta.of(p),
            groups: self.groups,
        }
    }
}

/// Conv1dBlock: conv, GroupNorm, Mish.
#[derive(Debug, Clone)]
pub(super) struct Block {
    pub(super) conv: Conv,
    pub(super) norm: NormMish,
}

/// What a [`Block`] keeps for its backward pass.
#[derive(Debug)]
pub(super) struct BlockTape {
    pub(super) input: Vec<f32>,
    /// The input's im2col windows (None for a 1-wide kernel: the input itself).
    pub(super) cols: Option<Vec<f32>>,
    pub(super) conv_out: Vec<f32>,
    pub(super) stats: Vec<GroupStats>,
}

impl BlockTape {
    pub(super) fn cols(&self) -> &[f32] {
        self.cols.as_deref().unwrap_or(&self.input)
    }
}

impl Block {
    pub(super) fn new(layout: &ParamLayout, spec: &ConvBlockSpec) -> Result<Block> {
        Ok(Block {
            conv: Conv::new(layout, &spec.conv)?,
            norm: NormMish {
                gamma: layout.slot(&spec.norm.weight.name)?,
                beta: layout.slot(&spec.norm.bias.name)?,
                groups: spec.norm.groups,
            },
        })
    }

    pub(super) fn forward(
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
        let (out, stats) = self.norm.norm(p).forward::<Mish>(&conv_out, batch);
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

    pub(super) fn backward(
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
        let dconv = self.norm.norm(p).backward::<Mish>(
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
