//! The network's shape ([`UnetConfig`]) and the named sizes ([`Preset`]).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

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
    /// The tokens every residual block attends to (`--fusion cross`), after the global condition
    /// in each row of the condition; none for a network conditioned by FiLM alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub context: Option<ContextShape>,
}

/// The tokens a U-Net attends to by cross-attention.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContextShape {
    /// Tokens per row.
    pub tokens: usize,
    /// Values per token.
    pub width: usize,
    /// Attention heads (dividing every level's channels).
    pub heads: usize,
}

/// The named model sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// `[8, 16, 32]`, embedding 16: tests and golden files.
    Tiny,
    /// `[32, 64, 128]`, embedding 64: CPU training in minutes.
    Small,
    /// `[64, 128, 256]`, embedding 256 (5.4M parameters on Push-T): diffusion_policy's network at a
    /// quarter of the paper's widths, the reference the issue tracker's PyTorch runs used.
    Reference,
    /// `[256, 512, 1024]`, embedding 256: the paper's Push-T network.
    Paper,
}

impl Preset {
    /// Parses `tiny`, `small`, `reference` or `paper`.
    pub fn parse(name: &str) -> Result<Preset> {
        match name {
            "tiny" => Ok(Preset::Tiny),
            "small" => Ok(Preset::Small),
            "reference" => Ok(Preset::Reference),
            "paper" => Ok(Preset::Paper),
            other => Err(Error::Setting {
                name: "preset",
                value: format!("`{other}`"),
                reason: "is unknown: use tiny, small, reference or paper".into(),
            }),
        }
    }

    /// The network of this size for the given action and condition widths.
    pub fn config(self, input_dim: usize, global_cond_dim: usize) -> UnetConfig {
        let (down_dims, step_embed_dim) = match self {
            Preset::Tiny => (vec![8, 16, 32], 16),
            Preset::Small => (vec![32, 64, 128], 64),
            Preset::Reference => (vec![64, 128, 256], 256),
            Preset::Paper => (vec![256, 512, 1024], 256),
        };
        UnetConfig {
            input_dim,
            global_cond_dim,
            step_embed_dim,
            down_dims,
            kernel_size: 5,
            groups: 8,
            context: None,
        }
    }
}

/// Changes to a preset's shape (`--down-dims`, `--step-embed-dim`, `--kernel-size`); each one
/// left out keeps the preset's value.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeOverrides {
    /// Channels per level of the down path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub down_dims: Option<Vec<usize>>,
    /// Width of the diffusion-step embedding.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_embed_dim: Option<usize>,
    /// Convolution kernel size (odd).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kernel_size: Option<usize>,
}

impl ShapeOverrides {
    /// Whether nothing is changed.
    pub fn is_empty(&self) -> bool {
        *self == ShapeOverrides::default()
    }

    /// `config` with these changes.
    pub fn apply(&self, mut config: UnetConfig) -> UnetConfig {
        if let Some(dims) = &self.down_dims {
            config.down_dims = dims.clone();
        }
        if let Some(d) = self.step_embed_dim {
            config.step_embed_dim = d;
        }
        if let Some(k) = self.kernel_size {
            config.kernel_size = k;
        }
        config
    }
}

impl UnetConfig {
    /// Checks the shape can be built and trained on `horizon` steps.
    pub fn validate(&self, horizon: usize) -> Result<()> {
        let levels = self.down_dims.len();
        if levels == 0 || self.down_dims.iter().any(|d| d % self.groups != 0) {
            return Err(Error::Setting {
                name: "down_dims",
                value: format!("{:?}", self.down_dims),
                reason: format!(
                    "must be non-empty multiples of the {} GroupNorm groups",
                    self.groups
                ),
            });
        }
        let factor = 1 << (levels - 1);
        if !horizon.is_multiple_of(factor) {
            return Err(Error::Setting {
                name: "the prediction horizon",
                value: horizon.to_string(),
                reason: format!(
                    "must be a multiple of {factor} for {levels} U-Net levels (chunks.pred_horizon)"
                ),
            });
        }
        if self.kernel_size.is_multiple_of(2) {
            return Err(Error::Setting {
                name: "kernel_size",
                value: self.kernel_size.to_string(),
                reason: "must be odd (the convolutions pad k / 2 on each side)".into(),
            });
        }
        if let Some(context) = &self.context {
            let divides = |c: &usize| context.heads > 0 && c.is_multiple_of(context.heads);
            if context.tokens == 0 || context.width == 0 || !self.down_dims.iter().all(divides) {
                return Err(Error::Setting {
                    name: "fusion heads",
                    value: context.heads.to_string(),
                    reason: format!(
                        "must divide every level's channels {:?} under --fusion cross",
                        self.down_dims
                    ),
                });
            }
        }
        if self.step_embed_dim < 4 || !self.step_embed_dim.is_multiple_of(2) {
            return Err(Error::Setting {
                name: "step_embed_dim",
                value: self.step_embed_dim.to_string(),
                reason: "must be even and at least 4".into(),
            });
        }
        Ok(())
    }

    /// Width of the FiLM condition: the step embedding and the global condition.
    pub fn cond_dim(&self) -> usize {
        self.step_embed_dim + self.global_cond_dim
    }

    /// Width of one row of the condition the network takes: the global condition, then the
    /// context's tokens.
    pub fn condition_width(&self) -> usize {
        self.global_cond_dim + self.context.map_or(0, |c| c.tokens * c.width)
    }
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
        assert_eq!(Preset::Reference.config(2, 40), reference_small);
        // The counts train/python/unet_torch.py prints for its presets.
        assert_eq!(Preset::Tiny.config(2, 40).param_count(), 88_794);
        assert_eq!(Preset::Small.config(2, 40).param_count(), 1_180_002);
    }
}
