//! ConditionalUnet1D as in diffusion_policy: residual blocks with FiLM conditioning on the diffusion
//! step embedding and the stacked observations, a down path, two mid blocks and an up path with skip
//! connections. Parameter names equal the reference `state_dict`, so torch weights load unchanged.

use candle_core::{Device, Tensor};

use super::layers::{Conv1d, ConvBlock, Linear, Upsample1d};
use crate::error::Result;
use crate::nn::spec::{step_embedding_values, LevelSpec, ResampleSpec, ResidualSpec, UnetConfig};
use crate::nn::weights::Weights;

/// ConditionalResidualBlock1D with FiLM: `h = scale * block0(x) + bias`, `out = block1(h) + res(x)`.
#[derive(Debug, Clone)]
struct ResidualBlock {
    blocks: [ConvBlock; 2],
    cond_encoder: Linear,
    residual: Option<Conv1d>,
}

impl ResidualBlock {
    fn new(weights: &Weights, spec: &ResidualSpec) -> Result<ResidualBlock> {
        Ok(ResidualBlock {
            blocks: [
                ConvBlock::new(weights, &spec.blocks[0])?,
                ConvBlock::new(weights, &spec.blocks[1])?,
            ],
            cond_encoder: Linear::new(weights, &spec.cond_encoder)?,
            residual: spec
                .residual_conv
                .as_ref()
                .map(|conv| Conv1d::new(weights, conv))
                .transpose()?,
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

impl Level {
    fn new(weights: &Weights, spec: &LevelSpec) -> Result<Level> {
        let (mut downsample, mut upsample) = (None, None);
        match &spec.resample {
            ResampleSpec::Keep => {}
            ResampleSpec::Down(conv) => downsample = Some(Conv1d::new(weights, conv)?),
            ResampleSpec::Up(up) => upsample = Some(Upsample1d::new(weights, up)?),
        }
        Ok(Level {
            blocks: [
                ResidualBlock::new(weights, &spec.blocks[0])?,
                ResidualBlock::new(weights, &spec.blocks[1])?,
            ],
            downsample,
            upsample,
        })
    }
}

/// The network, bound to a set of weights (trainable vars or plain tensors).
#[derive(Debug, Clone)]
pub struct CandleUnet {
    config: UnetConfig,
    step_encoder: [Linear; 2],
    down: Vec<Level>,
    mid: [ResidualBlock; 2],
    up: Vec<Level>,
    final_block: ConvBlock,
    final_conv: Conv1d,
}

impl CandleUnet {
    /// Binds `config` to `weights` (every parameter of [`UnetConfig::spec`] must be there). The
    /// graph has no cross-attention: a network with a context is the PyTorch goldens' to check.
    pub fn new(config: &UnetConfig, weights: &Weights) -> Result<CandleUnet> {
        if config.context.is_some() {
            return Err(crate::error::Error::Setting {
                name: "U-Net context",
                value: format!("{:?}", config.context),
                reason: "the candle reference graph has no cross-attention".into(),
            });
        }
        let spec = config.spec();
        let levels = |specs: &[LevelSpec]| -> Result<Vec<Level>> {
            specs
                .iter()
                .map(|level| Level::new(weights, level))
                .collect()
        };
        Ok(CandleUnet {
            config: config.clone(),
            step_encoder: [
                Linear::new(weights, &spec.step_encoder[0])?,
                Linear::new(weights, &spec.step_encoder[1])?,
            ],
            down: levels(&spec.down)?,
            mid: [
                ResidualBlock::new(weights, &spec.mid[0])?,
                ResidualBlock::new(weights, &spec.mid[1])?,
            ],
            up: levels(&spec.up)?,
            final_block: ConvBlock::new(weights, &spec.final_block)?,
            final_conv: Conv1d::new(weights, &spec.final_conv)?,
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
        let step = self.step_encoder[1].forward(&super::mish::apply(&h)?)?;
        let cond = Tensor::cat(&[&step, global_cond], 1)?;
        let mish_cond = super::mish::apply(&cond)?;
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
        // The up path takes the deepest skip first; the first level's output is never used (as upstream).
        for (level, skip) in self.up.iter().zip(skips.iter().rev()) {
            x = Tensor::cat(&[&x, skip], 2)?;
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

/// [`step_embedding_values`] as a tensor.
fn step_embedding(timesteps: &[f32], dim: usize, device: &Device) -> Result<Tensor> {
    let values = step_embedding_values(timesteps, dim);
    Ok(Tensor::from_vec(values, (timesteps.len(), dim), device)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::spec::Preset;

    #[test]
    fn forward_keeps_the_sample_shape() {
        let config = Preset::Tiny.config(2, 4);
        let weights = Weights::init(&config.param_specs(), 1).expect("init");
        let unet = CandleUnet::new(&config, &weights).expect("unet");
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
