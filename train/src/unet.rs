//! ConditionalUnet1D as in diffusion_policy: residual blocks with FiLM conditioning on the diffusion
//! step embedding and the stacked observations, a down path, two mid blocks and an up path with skip
//! connections. Parameter names equal the reference `state_dict`, so torch weights load unchanged.

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::layers::{Conv1d, ConvBlock, Linear, Upsample1d};
use crate::weights::{ParamSpec, Weights};
use crate::{Error, Result};

/// The network's shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnetConfig {
    /// Values per action step (the trajectory's channels).
    pub input_dim: usize,
    /// Width of the global condition (To stacked observation rows).
    pub global_cond_dim: usize,
    /// Width of the diffusion-step embedding.
    pub step_embed_dim: usize,
    /// Channels per level of the down path.
    pub down_dims: Vec<usize>,
    /// Convolution kernel size.
    pub kernel_size: usize,
    /// GroupNorm groups.
    pub groups: usize,
}

/// The named model sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// `[8, 16, 32]`, embedding 16: tests and golden files.
    Tiny,
    /// `[32, 64, 128]`, embedding 64: CPU training in minutes.
    Small,
    /// `[256, 512, 1024]`, embedding 256: the paper's Push-T network.
    Paper,
}

impl Preset {
    /// Parses `tiny`, `small` or `paper`.
    pub fn parse(name: &str) -> Result<Preset> {
        match name {
            "tiny" => Ok(Preset::Tiny),
            "small" => Ok(Preset::Small),
            "paper" => Ok(Preset::Paper),
            other => Err(Error::Invalid(format!(
                "unknown preset `{other}`: use tiny, small or paper"
            ))),
        }
    }

    /// The network of this size for the given action and condition widths.
    pub fn config(self, input_dim: usize, global_cond_dim: usize) -> UnetConfig {
        let (down_dims, step_embed_dim) = match self {
            Preset::Tiny => (vec![8, 16, 32], 16),
            Preset::Small => (vec![32, 64, 128], 64),
            Preset::Paper => (vec![256, 512, 1024], 256),
        };
        UnetConfig {
            input_dim,
            global_cond_dim,
            step_embed_dim,
            down_dims,
            kernel_size: 5,
            groups: 8,
        }
    }
}

impl UnetConfig {
    /// Checks the shape can be built and trained on `horizon` steps.
    pub fn validate(&self, horizon: usize) -> Result<()> {
        let levels = self.down_dims.len();
        if levels == 0 || self.down_dims.iter().any(|d| d % self.groups != 0) {
            return Err(Error::Invalid(format!(
                "down_dims {:?} must be non-empty multiples of the {} GroupNorm groups",
                self.down_dims, self.groups
            )));
        }
        let factor = 1 << (levels - 1);
        if !horizon.is_multiple_of(factor) {
            return Err(Error::Invalid(format!(
                "the prediction horizon {horizon} must be a multiple of {factor} for {levels} U-Net levels (chunks.pred_horizon)"
            )));
        }
        if self.step_embed_dim < 4 || !self.step_embed_dim.is_multiple_of(2) {
            return Err(Error::Invalid(format!(
                "step_embed_dim {} must be even and at least 4",
                self.step_embed_dim
            )));
        }
        Ok(())
    }

    fn cond_dim(&self) -> usize {
        self.step_embed_dim + self.global_cond_dim
    }

    /// Every parameter, in the order the reference registers them.
    pub fn param_specs(&self) -> Vec<ParamSpec> {
        let (k, cond) = (self.kernel_size, self.cond_dim());
        let d = self.step_embed_dim;
        let mut specs = Linear::specs("diffusion_step_encoder.1", d, 4 * d);
        specs.extend(Linear::specs("diffusion_step_encoder.3", 4 * d, d));
        let dims = self.all_dims();
        let levels = self.down_dims.len();
        for (i, pair) in dims.windows(2).enumerate() {
            let (di, dout) = (pair[0], pair[1]);
            let name = format!("down_modules.{i}");
            specs.extend(residual_specs(&format!("{name}.0"), di, dout, cond, k));
            specs.extend(residual_specs(&format!("{name}.1"), dout, dout, cond, k));
            if i + 1 < levels {
                specs.extend(Conv1d::specs(&format!("{name}.2.conv"), dout, dout, 3));
            }
        }
        let mid = self.down_dims[levels - 1];
        for i in 0..2 {
            specs.extend(residual_specs(
                &format!("mid_modules.{i}"),
                mid,
                mid,
                cond,
                k,
            ));
        }
        for (i, (di, dout)) in self.up_pairs().into_iter().enumerate() {
            let name = format!("up_modules.{i}");
            specs.extend(residual_specs(&format!("{name}.0"), 2 * dout, di, cond, k));
            specs.extend(residual_specs(&format!("{name}.1"), di, di, cond, k));
            specs.extend(Upsample1d::specs(&format!("{name}.2.conv"), di));
        }
        let start = self.down_dims[0];
        specs.extend(ConvBlock::specs("final_conv.0", start, start, k));
        specs.extend(Conv1d::specs("final_conv.1", start, self.input_dim, 1));
        specs
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.param_specs()
            .iter()
            .map(|s| s.shape.iter().product::<usize>())
            .sum()
    }

    fn all_dims(&self) -> Vec<usize> {
        std::iter::once(self.input_dim)
            .chain(self.down_dims.iter().copied())
            .collect()
    }

    /// `(d_in, d_out)` of the up levels: the down pairs after the first, reversed.
    fn up_pairs(&self) -> Vec<(usize, usize)> {
        let dims = self.all_dims();
        dims.windows(2)
            .skip(1)
            .rev()
            .map(|p| (p[0], p[1]))
            .collect()
    }
}

fn residual_specs(
    name: &str,
    inputs: usize,
    outputs: usize,
    cond: usize,
    k: usize,
) -> Vec<ParamSpec> {
    let mut specs = ConvBlock::specs(&format!("{name}.blocks.0"), inputs, outputs, k);
    specs.extend(ConvBlock::specs(
        &format!("{name}.blocks.1"),
        outputs,
        outputs,
        k,
    ));
    specs.extend(Linear::specs(
        &format!("{name}.cond_encoder.1"),
        cond,
        2 * outputs,
    ));
    if inputs != outputs {
        specs.extend(Conv1d::specs(
            &format!("{name}.residual_conv"),
            inputs,
            outputs,
            1,
        ));
    }
    specs
}

/// ConditionalResidualBlock1D with FiLM: `h = scale * block0(x) + bias`, `out = block1(h) + res(x)`.
#[derive(Debug, Clone)]
struct ResidualBlock {
    blocks: [ConvBlock; 2],
    cond_encoder: Linear,
    residual: Option<Conv1d>,
}

impl ResidualBlock {
    fn new(weights: &Weights, name: &str, groups: usize) -> Result<ResidualBlock> {
        let residual = if weights.contains(&format!("{name}.residual_conv.weight")) {
            Some(Conv1d::new(weights, &format!("{name}.residual_conv"), 1)?)
        } else {
            None
        };
        Ok(ResidualBlock {
            blocks: [
                ConvBlock::new(weights, &format!("{name}.blocks.0"), groups)?,
                ConvBlock::new(weights, &format!("{name}.blocks.1"), groups)?,
            ],
            cond_encoder: Linear::new(weights, &format!("{name}.cond_encoder.1"))?,
            residual,
        })
    }

    /// `x` is `(B, L, C_in)`, `mish_cond` is `Mish(cond)` as `(B, cond_dim)`.
    fn forward(&self, x: &Tensor, mish_cond: &Tensor) -> Result<Tensor> {
        let h = self.blocks[0].forward(x)?;
        let (b, _, c) = h.dims3()?;
        let film = self.cond_encoder.forward(mish_cond)?;
        let scale = film.narrow(1, 0, c)?.reshape((b, 1, c))?;
        let bias = film.narrow(1, c, c)?.reshape((b, 1, c))?;
        let h = h.broadcast_mul(&scale)?.broadcast_add(&bias)?;
        let h = self.blocks[1].forward(&h)?;
        let skip = match &self.residual {
            Some(conv) => conv.forward(x)?,
            None => x.clone(),
        };
        Ok((h + skip)?)
    }
}

/// One level of the down or up path.
#[derive(Debug, Clone)]
struct Level {
    blocks: [ResidualBlock; 2],
    downsample: Option<Conv1d>,
    upsample: Option<Upsample1d>,
}

/// The network, bound to a set of weights (trainable vars or plain tensors).
#[derive(Debug, Clone)]
pub struct Unet {
    config: UnetConfig,
    step_encoder: [Linear; 2],
    down: Vec<Level>,
    mid: [ResidualBlock; 2],
    up: Vec<Level>,
    final_block: ConvBlock,
    final_conv: Conv1d,
}

impl Unet {
    /// Binds `config` to `weights` (every parameter of [`UnetConfig::param_specs`] must be there).
    pub fn new(config: &UnetConfig, weights: &Weights) -> Result<Unet> {
        let g = config.groups;
        let levels = config.down_dims.len();
        let mut down = Vec::new();
        for i in 0..levels {
            let name = format!("down_modules.{i}");
            down.push(Level {
                blocks: [
                    ResidualBlock::new(weights, &format!("{name}.0"), g)?,
                    ResidualBlock::new(weights, &format!("{name}.1"), g)?,
                ],
                downsample: if i + 1 < levels {
                    Some(Conv1d::new(weights, &format!("{name}.2.conv"), 2)?)
                } else {
                    None
                },
                upsample: None,
            });
        }
        let mut up = Vec::new();
        for i in 0..levels - 1 {
            let name = format!("up_modules.{i}");
            up.push(Level {
                blocks: [
                    ResidualBlock::new(weights, &format!("{name}.0"), g)?,
                    ResidualBlock::new(weights, &format!("{name}.1"), g)?,
                ],
                downsample: None,
                upsample: Some(Upsample1d::new(weights, &format!("{name}.2.conv"))?),
            });
        }
        Ok(Unet {
            config: config.clone(),
            step_encoder: [
                Linear::new(weights, "diffusion_step_encoder.1")?,
                Linear::new(weights, "diffusion_step_encoder.3")?,
            ],
            down,
            mid: [
                ResidualBlock::new(weights, "mid_modules.0", g)?,
                ResidualBlock::new(weights, "mid_modules.1", g)?,
            ],
            up,
            final_block: ConvBlock::new(weights, "final_conv.0", g)?,
            final_conv: Conv1d::new(weights, "final_conv.1", 1)?,
        })
    }

    /// The shape it was built with.
    pub fn config(&self) -> &UnetConfig {
        &self.config
    }

    /// Predicts from `sample` `(B, T, input_dim)` at diffusion steps `timesteps` (one per row) under
    /// `global_cond` `(B, global_cond_dim)`; the output has the sample's shape.
    pub fn forward(
        &self,
        sample: &Tensor,
        timesteps: &[f32],
        global_cond: &Tensor,
    ) -> Result<Tensor> {
        let embedding = step_embedding(timesteps, self.config.step_embed_dim, sample.device())?;
        let h = self.step_encoder[0].forward(&embedding)?;
        let step = self.step_encoder[1].forward(&crate::mish::apply(&h)?)?;
        let cond = Tensor::cat(&[&step, global_cond], 1)?;
        let mish_cond = crate::mish::apply(&cond)?;
        let mut x = sample.clone();
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            x = level.blocks[0].forward(&x, &mish_cond)?;
            x = level.blocks[1].forward(&x, &mish_cond)?;
            skips.push(x.clone());
            if let Some(down) = &level.downsample {
                x = down.forward(&x)?;
            }
        }
        for block in &self.mid {
            x = block.forward(&x, &mish_cond)?;
        }
        // The up path pops the deepest skip first; the first level's output is never used (as upstream).
        for level in &self.up {
            let skip = skips
                .pop()
                .ok_or_else(|| Error::Invalid("U-Net skip stack is empty".into()))?;
            x = Tensor::cat(&[&x, &skip], 2)?;
            x = level.blocks[0].forward(&x, &mish_cond)?;
            x = level.blocks[1].forward(&x, &mish_cond)?;
            if let Some(up) = &level.upsample {
                x = up.forward(&x)?;
            }
        }
        let x = self.final_block.forward(&x)?;
        self.final_conv.forward(&x)
    }
}

/// Sinusoidal embedding of the diffusion step, sin half first: `f_i = exp(-i ln(10000) / (half - 1))`.
fn step_embedding(timesteps: &[f32], dim: usize, device: &Device) -> Result<Tensor> {
    let values = step_embedding_values(timesteps, dim);
    Ok(Tensor::from_vec(values, (timesteps.len(), dim), device)?)
}

/// The values of [`step_embedding`], `timesteps.len() x dim` row-major.
pub(crate) fn step_embedding_values(timesteps: &[f32], dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half as f64 - 1.0);
    let mut values = Vec::with_capacity(timesteps.len() * dim);
    for t in timesteps {
        let t = f64::from(*t);
        let freqs = (0..half).map(|i| (-(i as f64) * scale).exp() * t);
        let freqs: Vec<f64> = freqs.collect();
        values.extend(freqs.iter().map(|a| a.sin() as f32));
        values.extend(freqs.iter().map(|a| a.cos() as f32));
    }
    values
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_preset_has_the_reference_parameter_count() {
        assert_eq!(Preset::Paper.config(2, 40).param_count(), 65_783_298);
        let mut reference_small = Preset::Paper.config(2, 40);
        reference_small.down_dims = vec![64, 128, 256];
        assert_eq!(reference_small.param_count(), 5_412_162);
        // The counts train/python/unet_torch.py prints for its presets.
        assert_eq!(Preset::Tiny.config(2, 40).param_count(), 88_794);
        assert_eq!(Preset::Small.config(2, 40).param_count(), 1_180_002);
    }

    #[test]
    fn forward_keeps_the_sample_shape() {
        let config = Preset::Tiny.config(2, 4);
        let weights = Weights::init(&config.param_specs(), 1).expect("init");
        let unet = Unet::new(&config, &weights).expect("unet");
        let sample = Tensor::zeros((3, 16, 2), candle_core::DType::F32, &Device::Cpu).expect("x");
        let cond = Tensor::ones((3, 4), candle_core::DType::F32, &Device::Cpu).expect("c");
        let out = unet
            .forward(&sample, &[0.0, 5.0, 99.0], &cond)
            .expect("forward");
        assert_eq!(out.dims(), &[3, 16, 2]);
        assert!(config.validate(16).is_ok());
        assert!(config.validate(6).is_err());
    }
}
