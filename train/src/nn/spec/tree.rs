//! The U-Net as a typed tree of its layers ([`UnetSpec`], diffusion_policy's ConditionalUnet1D
//! module by module), each leaf holding its parameters' specs with their torch `state_dict` names:
//! the one place those names are made. The parameter list ([`UnetConfig::param_specs`]) is
//! generated from the tree, and the fast network (`net`) and the candle reference graph (`reference::unet`)
//! walk the same tree to find their parameters.

use super::config::UnetConfig;
use super::layout::{Init, ParamSpec};

/// A Linear layer: weight `(outputs, inputs)` and bias.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearSpec {
    /// `{name}.weight`.
    pub weight: ParamSpec,
    /// `{name}.bias`.
    pub bias: ParamSpec,
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
}

/// A Conv1d with "same" padding (`kernel / 2`): weight `(outputs, inputs, kernel)` and bias.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvSpec {
    /// `{name}.weight`.
    pub weight: ParamSpec,
    /// `{name}.bias`.
    pub bias: ParamSpec,
    /// Input channels.
    pub inputs: usize,
    /// Output channels.
    pub outputs: usize,
    /// Taps.
    pub kernel: usize,
    /// 1, or 2 for Downsample1d.
    pub stride: usize,
}

/// Upsample1d's `ConvTranspose1d(C, C, 4, 2, 1)`: weight `(C_in, C_out, 4)` and bias.
#[derive(Debug, Clone, PartialEq)]
pub struct UpsampleSpec {
    /// `{name}.weight`.
    pub weight: ParamSpec,
    /// `{name}.bias`.
    pub bias: ParamSpec,
    /// Channels in and out.
    pub channels: usize,
}

/// GroupNorm: a scale (ones) and a shift (zeros) per channel.
#[derive(Debug, Clone, PartialEq)]
pub struct NormSpec {
    /// The scale, `{name}.weight`.
    pub weight: ParamSpec,
    /// The shift, `{name}.bias`.
    pub bias: ParamSpec,
    /// Groups the channels are normalized in.
    pub groups: usize,
}

/// Conv1dBlock: `block.0` a Conv1d, `block.1` a GroupNorm, then Mish (no parameters).
#[derive(Debug, Clone, PartialEq)]
pub struct ConvBlockSpec {
    /// `{name}.block.0`.
    pub conv: ConvSpec,
    /// `{name}.block.1`.
    pub norm: NormSpec,
}

/// ConditionalResidualBlock1D: two Conv1dBlocks with FiLM between them (`cond_encoder.1`, after
/// Mish) and a 1x1 convolution on the skip when the width changes.
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualSpec {
    /// `{name}.blocks.0` and `{name}.blocks.1`.
    pub blocks: [ConvBlockSpec; 2],
    /// `{name}.cond_encoder.1`: the condition to a scale and a bias per output channel.
    pub cond_encoder: LinearSpec,
    /// `{name}.residual_conv`, where inputs and outputs differ.
    pub residual_conv: Option<ConvSpec>,
    /// `{name}.cross`, under `--fusion cross`.
    pub cross: Option<CrossSpec>,
}

/// Cross-attention of a residual block's output to the context's tokens, added to the output:
/// `out(attend(q(norm(x)), kv(tokens)))`.
#[derive(Debug, Clone, PartialEq)]
pub struct CrossSpec {
    /// `{name}.norm`: a LayerNorm over the channels.
    pub norm: NormSpec,
    /// `{name}.q`: the queries, channels to channels.
    pub q: LinearSpec,
    /// `{name}.kv`: a token to its key and its value, side by side.
    pub kv: LinearSpec,
    /// `{name}.out`: the attended values back to the channels.
    pub out: LinearSpec,
    /// Attention heads.
    pub heads: usize,
}

/// What follows a level's two residual blocks.
#[derive(Debug, Clone, PartialEq)]
pub enum ResampleSpec {
    /// Nothing (the deepest down level).
    Keep,
    /// Downsample1d, `{level}.2.conv`: a stride-2 convolution of 3 taps.
    Down(ConvSpec),
    /// Upsample1d, `{level}.2.conv`.
    Up(UpsampleSpec),
}

/// One level of the down or up path (`down_modules.{i}`, `up_modules.{i}`).
#[derive(Debug, Clone, PartialEq)]
pub struct LevelSpec {
    /// `{level}.0` and `{level}.1`.
    pub blocks: [ResidualSpec; 2],
    /// `{level}.2`.
    pub resample: ResampleSpec,
}

/// The whole network, module by module.
#[derive(Debug, Clone, PartialEq)]
pub struct UnetSpec {
    /// `diffusion_step_encoder.1` and `.3` (Mish between them).
    pub step_encoder: [LinearSpec; 2],
    /// `down_modules`, outermost first.
    pub down: Vec<LevelSpec>,
    /// `mid_modules`.
    pub mid: [ResidualSpec; 2],
    /// `up_modules`, innermost first.
    pub up: Vec<LevelSpec>,
    /// `final_conv.0`.
    pub final_block: ConvBlockSpec,
    /// `final_conv.1`: a 1x1 convolution to the action channels.
    pub final_conv: ConvSpec,
}

impl UnetConfig {
    /// The network of this shape as a tree of layers.
    pub fn spec(&self) -> UnetSpec {
        let (k, g, cond) = (self.kernel_size, self.groups, self.cond_dim());
        let context = self.context;
        let residual = |name: &str, inputs, outputs| {
            let mut block = residual(name, inputs, outputs, cond, k, g);
            block.cross =
                context.map(|c| cross(&format!("{name}.cross"), outputs, c.width, c.heads));
            block
        };
        let d = self.step_embed_dim;
        let dims: Vec<usize> = std::iter::once(self.input_dim)
            .chain(self.down_dims.iter().copied())
            .collect();
        let levels = self.down_dims.len();
        let down = dims
            .windows(2)
            .enumerate()
            .map(|(i, pair)| {
                let (inputs, outputs) = (pair[0], pair[1]);
                let name = format!("down_modules.{i}");
                LevelSpec {
                    blocks: [
                        residual(&format!("{name}.0"), inputs, outputs),
                        residual(&format!("{name}.1"), outputs, outputs),
                    ],
                    resample: if i + 1 < levels {
                        ResampleSpec::Down(conv(&format!("{name}.2.conv"), outputs, outputs, 3, 2))
                    } else {
                        ResampleSpec::Keep
                    },
                }
            })
            .collect();
        let mid = self.down_dims[levels - 1];
        // The down pairs after the first, reversed: each level takes [x, skip] (twice its outer
        // width) down to its inner width.
        let up = dims[1..]
            .windows(2)
            .rev()
            .enumerate()
            .map(|(i, pair)| {
                let (inner, outer) = (pair[0], pair[1]);
                let name = format!("up_modules.{i}");
                LevelSpec {
                    blocks: [
                        residual(&format!("{name}.0"), 2 * outer, inner),
                        residual(&format!("{name}.1"), inner, inner),
                    ],
                    resample: ResampleSpec::Up(upsample(&format!("{name}.2.conv"), inner)),
                }
            })
            .collect();
        let start = self.down_dims[0];
        UnetSpec {
            step_encoder: [
                linear("diffusion_step_encoder.1", d, 4 * d),
                linear("diffusion_step_encoder.3", 4 * d, d),
            ],
            down,
            mid: [
                residual("mid_modules.0", mid, mid),
                residual("mid_modules.1", mid, mid),
            ],
            up,
            final_block: conv_block("final_conv.0", start, start, k, g),
            final_conv: conv("final_conv.1", start, self.input_dim, 1, 1),
        }
    }

    /// Every parameter, in the order the reference registers them ([`UnetSpec::params`]).
    pub fn param_specs(&self) -> Vec<ParamSpec> {
        self.spec().params()
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        ParamSpec::count(&self.param_specs())
    }
}

impl UnetSpec {
    /// Every parameter, in the order the reference registers them (its `state_dict` order).
    pub fn params(&self) -> Vec<ParamSpec> {
        let mut out = Vec::new();
        for linear in &self.step_encoder {
            linear.collect(&mut out);
        }
        for level in &self.down {
            level.collect(&mut out);
        }
        for block in &self.mid {
            block.collect(&mut out);
        }
        for level in &self.up {
            level.collect(&mut out);
        }
        self.final_block.collect(&mut out);
        self.final_conv.collect(&mut out);
        out
    }
}

/// A layer's parameters in registration order.
trait Params {
    fn collect(&self, out: &mut Vec<ParamSpec>);
}

impl Params for LinearSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        out.extend([self.weight.clone(), self.bias.clone()]);
    }
}

impl Params for ConvSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        out.extend([self.weight.clone(), self.bias.clone()]);
    }
}

impl Params for UpsampleSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        out.extend([self.weight.clone(), self.bias.clone()]);
    }
}

impl Params for NormSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        out.extend([self.weight.clone(), self.bias.clone()]);
    }
}

impl Params for ConvBlockSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        self.conv.collect(out);
        self.norm.collect(out);
    }
}

impl Params for ResidualSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        for block in &self.blocks {
            block.collect(out);
        }
        self.cond_encoder.collect(out);
        if let Some(conv) = &self.residual_conv {
            conv.collect(out);
        }
        if let Some(cross) = &self.cross {
            cross.norm.collect(out);
            cross.q.collect(out);
            cross.kv.collect(out);
            cross.out.collect(out);
        }
    }
}

impl Params for LevelSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        for block in &self.blocks {
            block.collect(out);
        }
        match &self.resample {
            ResampleSpec::Keep => {}
            ResampleSpec::Down(conv) => conv.collect(out),
            ResampleSpec::Up(upsample) => upsample.collect(out),
        }
    }
}

/// `{name}.weight` of `shape` and `{name}.bias` of `outputs`, both uniform in `±1/sqrt(fan_in)`.
pub(crate) fn weight_and_bias(
    name: &str,
    shape: Vec<usize>,
    outputs: usize,
    fan_in: usize,
) -> (ParamSpec, ParamSpec) {
    let init = Init::Uniform { fan_in };
    let weight = ParamSpec {
        name: format!("{name}.weight"),
        shape,
        init,
    };
    let bias = ParamSpec {
        name: format!("{name}.bias"),
        shape: vec![outputs],
        init,
    };
    (weight, bias)
}

/// `{name}.weight` `(outputs, inputs)` and `{name}.bias`, torch's default init.
pub(crate) fn linear(name: &str, inputs: usize, outputs: usize) -> LinearSpec {
    let (weight, bias) = weight_and_bias(name, vec![outputs, inputs], outputs, inputs);
    LinearSpec {
        weight,
        bias,
        inputs,
        outputs,
    }
}

fn conv(name: &str, inputs: usize, outputs: usize, kernel: usize, stride: usize) -> ConvSpec {
    let shape = vec![outputs, inputs, kernel];
    let (weight, bias) = weight_and_bias(name, shape, outputs, inputs * kernel);
    ConvSpec {
        weight,
        bias,
        inputs,
        outputs,
        kernel,
        stride,
    }
}

/// torch computes a transposed convolution's fan-in from `weight.size(1) * kernel`.
fn upsample(name: &str, channels: usize) -> UpsampleSpec {
    let shape = vec![channels, channels, 4];
    let (weight, bias) = weight_and_bias(name, shape, channels, channels * 4);
    UpsampleSpec {
        weight,
        bias,
        channels,
    }
}

/// A GroupNorm of `channels` in `groups`: scale ones, shift zeros.
pub(crate) fn norm(name: &str, channels: usize, groups: usize) -> NormSpec {
    let param = |part: &str, init| ParamSpec {
        name: format!("{name}.{part}"),
        shape: vec![channels],
        init,
    };
    NormSpec {
        weight: param("weight", Init::Ones),
        bias: param("bias", Init::Zeros),
        groups,
    }
}

fn conv_block(
    name: &str,
    inputs: usize,
    outputs: usize,
    kernel: usize,
    groups: usize,
) -> ConvBlockSpec {
    ConvBlockSpec {
        conv: conv(&format!("{name}.block.0"), inputs, outputs, kernel, 1),
        norm: norm(&format!("{name}.block.1"), outputs, groups),
    }
}

fn residual(
    name: &str,
    inputs: usize,
    outputs: usize,
    cond: usize,
    kernel: usize,
    groups: usize,
) -> ResidualSpec {
    ResidualSpec {
        blocks: [
            conv_block(&format!("{name}.blocks.0"), inputs, outputs, kernel, groups),
            conv_block(
                &format!("{name}.blocks.1"),
                outputs,
                outputs,
                kernel,
                groups,
            ),
        ],
        cond_encoder: linear(&format!("{name}.cond_encoder.1"), cond, 2 * outputs),
        residual_conv: (inputs != outputs)
            .then(|| conv(&format!("{name}.residual_conv"), inputs, outputs, 1, 1)),
        cross: None,
    }
}

/// The cross-attention `name` of a block of `channels` to tokens of `width` values.
fn cross(name: &str, channels: usize, width: usize, heads: usize) -> CrossSpec {
    CrossSpec {
        norm: norm(&format!("{name}.norm"), channels, 1),
        q: linear(&format!("{name}.q"), channels, channels),
        kv: linear(&format!("{name}.kv"), width, 2 * channels),
        out: linear(&format!("{name}.out"), channels, channels),
        heads,
    }
}
