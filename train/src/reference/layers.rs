//! The U-Net's layers in a channels-last layout `(B, L, C)`, avoiding candle 0.11.1's CPU conv ops
//! (wrong weight gradients for batch > 1, no transposed-conv backward): convolutions are a fused
//! im2col followed by one 2-D matmul against torch's `(C_out, C_in * K)` weight, the transposed
//! convolution is its polyphase rewrite, GroupNorm and Mish are fused ops (`fused.rs`, `mish.rs`).

use candle_core::Tensor;

use super::fused::{group_norm, ColumnOrder, Im2Col};
use crate::error::Result;
use crate::nn::spec::{ConvBlockSpec, ConvSpec, LinearSpec, NormSpec, UpsampleSpec};
use crate::nn::weights::Weights;

/// A Linear layer: `x W^T + b` on `(B, in)` rows.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    /// The layer `spec` from `weights`.
    pub fn new(weights: &Weights, spec: &LinearSpec) -> Result<Linear> {
        Ok(Linear {
            weight: weights.get(&spec.weight.name)?,
            bias: weights.get(&spec.bias.name)?,
        })
    }

    /// Applies the layer to `(B, inputs)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.matmul(&self.weight.t()?)?.broadcast_add(&self.bias)?)
    }
}

/// A 1-D convolution with "same" padding (`K / 2`) and stride 1 or 2, channels-last.
#[derive(Debug, Clone)]
pub struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    kernel: usize,
    stride: usize,
}

impl Conv1d {
    /// The layer `spec` from `weights`.
    pub fn new(weights: &Weights, spec: &ConvSpec) -> Result<Conv1d> {
        let weight = weights.get(&spec.weight.name)?;
        let (outputs, inputs, kernel) = weight.dims3()?;
        Ok(Conv1d {
            weight: weight.reshape((outputs, inputs * kernel))?,
            bias: weights.get(&spec.bias.name)?,
            kernel,
            stride: spec.stride,
        })
    }

    /// Applies the convolution to `(B, L, C_in)`, giving `(B, L / stride, C_out)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, l, c) = x.dims3()?;
        let out_len = l / self.stride;
        let cols = if self.kernel == 1 {
            x.reshape((b * l, c))?
        } else {
            Im2Col {
                kernel: self.kernel,
                pad: self.kernel / 2,
                stride: self.stride,
                order: ColumnOrder::ChannelMajor,
            }
            .apply(x)?
        };
        let y = cols.matmul(&self.weight.t()?)?.broadcast_add(&self.bias)?;
        Ok(y.reshape((b, out_len, ()))?)
    }
}

/// `ConvTranspose1d(C, C, 4, stride 2, padding 1)` (diffusion_policy's Upsample1d) as its polyphase
/// rewrite: `y[2m] = x[m-1] W3 + x[m] W1`, `y[2m+1] = x[m] W2 + x[m+1] W0`.
#[derive(Debug, Clone)]
pub struct Upsample1d {
    /// `(3 C, 2 C)`: rows for x[m-1], x[m], x[m+1]; columns for the even and odd outputs.
    blocks: Tensor,
    bias: Tensor,
}

impl Upsample1d {
    /// The layer `spec` from `weights`.
    pub fn new(weights: &Weights, spec: &UpsampleSpec) -> Result<Upsample1d> {
        let weight = weights.get(&spec.weight.name)?;
        let (inputs, outputs, _) = weight.dims3()?;
        let tap = |k: usize| weight.narrow(2, k, 1)?.squeeze(2);
        let zeros = Tensor::zeros((inputs, outputs), weight.dtype(), weight.device())?;
        let blocks = Tensor::cat(
            &[
                Tensor::cat(&[tap(3)?, zeros.clone()], 1)?,
                Tensor::cat(&[tap(1)?, tap(2)?], 1)?,
                Tensor::cat(&[zeros, tap(0)?], 1)?,
            ],
            0,
        )?;
        Ok(Upsample1d {
            blocks,
            bias: weights.get(&spec.bias.name)?,
        })
    }

    /// Doubles the length of `(B, L, C)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, l, c) = x.dims3()?;
        let cols = Im2Col {
            kernel: 3,
            pad: 1,
            stride: 1,
            order: ColumnOrder::TapMajor,
        }
        .apply(x)?;
        let y = cols.matmul(&self.blocks)?.reshape((b, 2 * l, c))?;
        Ok(y.broadcast_add(&self.bias)?)
    }
}

/// GroupNorm over `(L, C / G)` per group, channels-last, eps 1e-5 as torch.
#[derive(Debug, Clone)]
pub struct GroupNorm {
    weight: Tensor,
    bias: Tensor,
    groups: usize,
}

impl GroupNorm {
    /// The layer `spec` from `weights`.
    pub fn new(weights: &Weights, spec: &NormSpec) -> Result<GroupNorm> {
        Ok(GroupNorm {
            weight: weights.get(&spec.weight.name)?,
            bias: weights.get(&spec.bias.name)?,
            groups: spec.groups,
        })
    }

    /// Normalizes `(B, L, C)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(group_norm(x, &self.weight, &self.bias, self.groups)?)
    }
}

/// `Conv1d -> GroupNorm -> Mish` (diffusion_policy's Conv1dBlock).
#[derive(Debug, Clone)]
pub struct ConvBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl ConvBlock {
    /// The block `spec` from `weights`.
    pub fn new(weights: &Weights, spec: &ConvBlockSpec) -> Result<ConvBlock> {
        Ok(ConvBlock {
            conv: Conv1d::new(weights, &spec.conv)?,
            norm: GroupNorm::new(weights, &spec.norm)?,
        })
    }

    /// Applies the block to `(B, L, C_in)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.norm.forward(&self.conv.forward(x)?)?;
        Ok(super::mish::apply(&h)?)
    }
}
