//! The fusion of a policy's inputs into one condition ([`Fusion`]): each input (a camera's
//! features over the observed steps, the state window, the instruction's embedding) projected by a
//! Linear layer to one width `d`, the tokens passed through pre-norm multi-head self-attention
//! layers (`x + attn(norm(x))`), a final LayerNorm, and their mean: the U-Net's global condition
//! under `--fusion pooled`; under `--fusion cross` the fused tokens follow the mean, for the
//! U-Net's blocks to attend to. A hand-written forward and backward pass; the same module in torch
//! is `train/python/fusion_torch.py`. The network that feeds the fused condition to the U-Net is
//! [`FusedNet`] (`net`). Its layers (multi-head attention, LayerNorm) are the network's own
//! (`crate::nn::unet::attention`, `crate::nn::unet::layer_norm`), shared with the U-Net's cross-attention.

mod net;

pub use net::{FusedInput, FusedNet, FusedTape, TextRows, TextShape};

use crate::nn::unet::attention::{self, AttentionTape, SelfAttention};
use crate::nn::unet::layer_norm::{LayerNorm, NormTape};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::nn::spec::{linear, norm, ContextShape, LinearSpec, NormSpec, ParamLayout, ParamSpec};
use crate::nn::unet::dense::Dense;

/// How a policy's inputs reach the U-Net.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FusionMode {
    /// Concatenated into the global condition (diffusion_policy's `obs_as_global_cond`).
    Concat,
    /// Projected to tokens, fused by self-attention and averaged into the global condition.
    Pooled,
    /// As `Pooled`, and every residual block of the U-Net attends to the fused tokens.
    Cross,
}

impl FusionMode {
    /// The mode named `name` (`concat`, `pooled`, `cross`).
    pub fn from_name(name: &str) -> Result<FusionMode> {
        match name {
            "concat" => Ok(FusionMode::Concat),
            "pooled" => Ok(FusionMode::Pooled),
            "cross" => Ok(FusionMode::Cross),
            other => Err(Error::Setting {
                name: "fusion",
                value: other.into(),
                reason: "one of concat, pooled, cross".into(),
            }),
        }
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            FusionMode::Concat => "concat",
            FusionMode::Pooled => "pooled",
            FusionMode::Cross => "cross",
        }
    }
}

/// A run's fusion (`dpdata train --fusion pooled`, `--fusion-width`, `--fusion-heads`,
/// `--fusion-layers`), recorded in `run.json`; its inputs follow from the run's observation and
/// instruction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionSettings {
    /// How the fused tokens reach the U-Net (`pooled`).
    pub mode: FusionMode,
    /// The token width `d`.
    pub width: usize,
    /// Attention heads (dividing `width`).
    pub heads: usize,
    /// Self-attention layers.
    pub layers: usize,
}

impl Default for FusionSettings {
    /// `pooled`, `d` 256, 4 heads, one layer.
    fn default() -> FusionSettings {
        FusionSettings {
            mode: FusionMode::Pooled,
            width: 256,
            heads: 4,
            layers: 1,
        }
    }
}

impl FusionSettings {
    /// The tokens a U-Net attends to under this fusion of `tokens` inputs: some under `cross`
    /// only.
    pub fn context(&self, tokens: usize) -> Option<ContextShape> {
        (self.mode == FusionMode::Cross).then_some(ContextShape {
            tokens,
            width: self.width,
            heads: self.heads,
        })
    }
}

/// The shape of a [`Fusion`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FusionConfig {
    /// The token width `d`.
    pub width: usize,
    /// Attention heads (dividing `width`).
    pub heads: usize,
    /// Self-attention layers.
    pub layers: usize,
    /// The width of each input, in token order.
    pub inputs: Vec<usize>,
    /// Whether each output row also holds the fused tokens after their mean (`--fusion cross`).
    pub keep_tokens: bool,
}

impl FusionConfig {
    /// The shape `settings` give over `inputs`.
    pub fn new(settings: &FusionSettings, inputs: Vec<usize>) -> FusionConfig {
        FusionConfig {
            width: settings.width,
            heads: settings.heads,
            layers: settings.layers,
            inputs,
            keep_tokens: settings.mode == FusionMode::Cross,
        }
    }

    fn check(&self) -> Result<()> {
        let bad = |name, value: usize, reason: &str| Error::Setting {
            name,
            value: value.to_string(),
            reason: reason.into(),
        };
        if self.width == 0 || self.heads == 0 || !self.width.is_multiple_of(self.heads) {
            return Err(bad(
                "fusion heads",
                self.heads,
                &format!("must divide the width {} (and be at least 1)", self.width),
            ));
        }
        if self.inputs.is_empty() || self.inputs.contains(&0) {
            return Err(bad(
                "fusion inputs",
                self.inputs.len(),
                "every input needs a width",
            ));
        }
        Ok(())
    }
}

/// The parameters of a fusion, in torch's `state_dict` names (`fusion_torch.py`'s module).
struct FusionSpec {
    projections: Vec<LinearSpec>,
    layers: Vec<(NormSpec, [LinearSpec; 2])>,
    norm: NormSpec,
}

impl FusionSpec {
    fn new(config: &FusionConfig) -> FusionSpec {
        let d = config.width;
        FusionSpec {
            projections: config
                .inputs
                .iter()
                .enumerate()
                .map(|(i, &width)| linear(&format!("proj.{i}"), width, d))
                .collect(),
            layers: (0..config.layers)
                .map(|l| {
                    (
                        norm(&format!("layers.{l}.norm"), d, 1),
                        attention::specs(&format!("layers.{l}.attn"), d),
                    )
                })
                .collect(),
            norm: norm("norm", d, 1),
        }
    }

    fn params(&self) -> Vec<ParamSpec> {
        let mut out = Vec::new();
        for p in &self.projections {
            out.extend([p.weight.clone(), p.bias.clone()]);
        }
        for (norm, [in_proj, out_proj]) in &self.layers {
            out.extend([norm.weight.clone(), norm.bias.clone()]);
            out.extend([in_proj.weight.clone(), in_proj.bias.clone()]);
            out.extend([out_proj.weight.clone(), out_proj.bias.clone()]);
        }
        out.extend([self.norm.weight.clone(), self.norm.bias.clone()]);
        out
    }
}

/// The fusion of a policy's inputs (see the module's doc).
#[derive(Debug, Clone)]
pub struct Fusion {
    config: FusionConfig,
    projections: Vec<Dense>,
    layers: Vec<(LayerNorm, SelfAttention)>,
    norm: LayerNorm,
    layout: ParamLayout,
}

/// What [`Fusion::forward`] keeps for [`Fusion::backward`].
#[derive(Debug)]
pub struct FusionTape {
    rows: usize,
    inputs: Vec<Vec<f32>>,
    layers: Vec<(NormTape, AttentionTape)>,
    norm: NormTape,
}

impl Fusion {
    /// The fusion of `config`'s shape.
    pub fn new(config: &FusionConfig) -> Result<Fusion> {
        config.check()?;
        let spec = FusionSpec::new(config);
        let layout = ParamLayout::new(spec.params());
        let projections = spec
            .projections
            .iter()
            .map(|p| Dense::new(&layout, p))
            .collect::<Result<_>>()?;
        let layers = spec
            .layers
            .iter()
            .map(|(n, a)| {
                Ok((
                    LayerNorm::new(&layout, n)?,
                    SelfAttention::new(&layout, a, config.heads)?,
                ))
            })
            .collect::<Result<_>>()?;
        Ok(Fusion {
            config: config.clone(),
            projections,
            layers,
            norm: LayerNorm::new(&layout, &spec.norm)?,
            layout,
        })
    }

    /// Where each parameter lives in the flat vector.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// Its shape.
    pub fn config(&self) -> &FusionConfig {
        &self.config
    }

    /// Its tokens: one per input.
    pub fn tokens(&self) -> usize {
        self.config.inputs.len()
    }

    /// The width of one output row: `d`, and the `T x d` fused tokens after it when kept.
    pub fn output_width(&self) -> usize {
        let d = self.config.width;
        d + if self.config.keep_tokens {
            self.tokens() * d
        } else {
            0
        }
    }

    /// The pooled condition `(rows, d)` of `inputs` (each `(rows, its width)`), each row followed
    /// by the fused tokens when they are kept, with the tape.
    pub fn forward(&self, params: &[f32], inputs: &[&[f32]]) -> Result<(Vec<f32>, FusionTape)> {
        self.check(params, inputs)?;
        let (t, d) = (self.tokens(), self.config.width);
        let rows = inputs[0].len() / self.config.inputs[0];
        // Tokens row-major: row b's token i at (b * t + i) * d.
        let mut x = vec![0.0f32; rows * t * d];
        for (i, (projection, input)) in self.projections.iter().zip(inputs).enumerate() {
            let projected = projection.forward(params, input, rows);
            for b in 0..rows {
                x[(b * t + i) * d..][..d].copy_from_slice(&projected[b * d..][..d]);
            }
        }
        let mut tapes = Vec::with_capacity(self.layers.len());
        for (norm, attention) in &self.layers {
            let (normed, norm_tape) = norm.forward(params, &x);
            let (attended, attention_tape) = attention.forward(params, &normed, t);
            x.iter_mut().zip(&attended).for_each(|(x, a)| *x += a);
            tapes.push((norm_tape, attention_tape));
        }
        let (fused, norm_tape) = self.norm.forward(params, &x);
        let width = self.output_width();
        let mut pooled = vec![0.0f32; rows * width];
        for b in 0..rows {
            let tokens = &fused[b * t * d..][..t * d];
            let row = &mut pooled[b * width..][..width];
            for token in tokens.chunks_exact(d) {
                row[..d]
                    .iter_mut()
                    .zip(token)
                    .for_each(|(p, v)| *p += v / t as f32);
            }
            if self.config.keep_tokens {
                row[d..].copy_from_slice(tokens);
            }
        }
        let tape = FusionTape {
            rows,
            inputs: inputs.iter().map(|i| i.to_vec()).collect(),
            layers: tapes,
            norm: norm_tape,
        };
        Ok((pooled, tape))
    }

    /// Every parameter's gradient (flat, in layout order) and each input's gradient, given the
    /// gradient of the loss with respect to the output (the pooled condition, and the kept tokens).
    pub fn backward(
        &self,
        params: &[f32],
        tape: &FusionTape,
        dpooled: &[f32],
    ) -> Result<(Vec<f32>, Vec<Vec<f32>>)> {
        let (t, d, rows) = (self.tokens(), self.config.width, tape.rows);
        let width = self.output_width();
        if dpooled.len() != rows * width {
            return Err(Error::Shape {
                what: "fusion output gradient".into(),
                unit: "value",
                got: dpooled.len(),
                expected: rows * width,
            });
        }
        let mut g = vec![0.0f32; self.layout.total()];
        let mut dfused: Vec<f32> = (0..rows * t)
            .flat_map(|bt| {
                dpooled[(bt / t) * width..][..d]
                    .iter()
                    .map(|v| v / t as f32)
            })
            .collect();
        if self.config.keep_tokens {
            for (b, row) in dpooled.chunks_exact(width).enumerate() {
                dfused[b * t * d..][..t * d]
                    .iter_mut()
                    .zip(&row[d..])
                    .for_each(|(g, v)| *g += v);
            }
        }
        let mut dx = self.norm.backward(params, &tape.norm, &dfused, &mut g);
        for ((norm, attention), (norm_tape, attention_tape)) in
            self.layers.iter().zip(&tape.layers).rev()
        {
            let dnormed = attention.backward(params, attention_tape, &dx, t, &mut g);
            let dthrough = norm.backward(params, norm_tape, &dnormed, &mut g);
            dx.iter_mut().zip(&dthrough).for_each(|(a, b)| *a += b);
        }
        let mut dinputs = Vec::with_capacity(t);
        for (i, (projection, input)) in self.projections.iter().zip(&tape.inputs).enumerate() {
            let dtoken: Vec<f32> = (0..rows)
                .flat_map(|b| dx[(b * t + i) * d..][..d].iter().copied())
                .collect();
            dinputs.push(projection.backward(params, input, &dtoken, rows, &mut g));
        }
        Ok((g, dinputs))
    }

    fn check(&self, params: &[f32], inputs: &[&[f32]]) -> Result<()> {
        if params.len() != self.layout.total() {
            return Err(Error::Shape {
                what: "fusion".into(),
                unit: "parameter",
                got: params.len(),
                expected: self.layout.total(),
            });
        }
        if inputs.len() != self.tokens() {
            return Err(Error::Shape {
                what: "fusion inputs".into(),
                unit: "input",
                got: inputs.len(),
                expected: self.tokens(),
            });
        }
        let rows = inputs[0].len() / self.config.inputs[0];
        for (input, &width) in inputs.iter().zip(&self.config.inputs) {
            if input.len() != rows * width {
                return Err(Error::Shape {
                    what: "a fusion input".into(),
                    unit: "value",
                    got: input.len(),
                    expected: rows * width,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests;
