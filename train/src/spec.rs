//! The U-Net's one definition: its shape ([`UnetConfig`], the [`Preset`]s), every parameter's
//! torch `state_dict` name, shape and initialisation ([`UnetConfig::param_specs`], built from the
//! per-layer specs here), the flat layout the fast network trains on ([`ParamLayout`], with
//! [`pack`]/[`unpack`] to and from torch's layout) and the step embedding. The fast network
//! (`net`), the checkpoint code (`weights`, `run`) and the candle reference graph (`unet`, tests
//! and the `reference` feature only) all read it.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// How a parameter starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// Uniform in `±1/sqrt(fan_in)` (torch's default for Conv1d, ConvTranspose1d and Linear).
    Uniform {
        /// Inputs feeding one output.
        fan_in: usize,
    },
    /// All ones (GroupNorm scale).
    Ones,
    /// All zeros (GroupNorm shift).
    Zeros,
}

/// One parameter: its torch `state_dict` name, shape and initialisation.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    /// The name, as in diffusion_policy's `state_dict`.
    pub name: String,
    /// The shape, in torch's layout.
    pub shape: Vec<usize>,
    /// How it starts.
    pub init: Init,
}

/// A Linear layer's weight `(outputs, inputs)` and bias.
pub fn linear(name: &str, inputs: usize, outputs: usize) -> Vec<ParamSpec> {
    weight_and_bias(name, vec![outputs, inputs], outputs, inputs)
}

/// A Conv1d's weight `(outputs, inputs, kernel)` and bias.
pub fn conv1d(name: &str, inputs: usize, outputs: usize, kernel: usize) -> Vec<ParamSpec> {
    weight_and_bias(
        name,
        vec![outputs, inputs, kernel],
        outputs,
        inputs * kernel,
    )
}

/// Upsample1d's `ConvTranspose1d(C, C, 4, 2, 1)`: weight `(C_in, C_out, 4)` and bias (torch computes
/// the fan-in from `weight.size(1) * kernel` for transposed convolutions).
pub fn upsample1d(name: &str, channels: usize) -> Vec<ParamSpec> {
    weight_and_bias(name, vec![channels, channels, 4], channels, channels * 4)
}

/// GroupNorm's scale (ones) and shift (zeros).
pub fn group_norm(name: &str, channels: usize) -> Vec<ParamSpec> {
    vec![
        ParamSpec {
            name: format!("{name}.weight"),
            shape: vec![channels],
            init: Init::Ones,
        },
        ParamSpec {
            name: format!("{name}.bias"),
            shape: vec![channels],
            init: Init::Zeros,
        },
    ]
}

/// Conv1dBlock: `block.0` a Conv1d, `block.1` a GroupNorm (then Mish, which has no parameters).
pub fn conv_block(name: &str, inputs: usize, outputs: usize, kernel: usize) -> Vec<ParamSpec> {
    let mut specs = conv1d(&format!("{name}.block.0"), inputs, outputs, kernel);
    specs.extend(group_norm(&format!("{name}.block.1"), outputs));
    specs
}

fn weight_and_bias(name: &str, shape: Vec<usize>, outputs: usize, fan_in: usize) -> Vec<ParamSpec> {
    let init = Init::Uniform { fan_in };
    vec![
        ParamSpec {
            name: format!("{name}.weight"),
            shape,
            init,
        },
        ParamSpec {
            name: format!("{name}.bias"),
            shape: vec![outputs],
            init,
        },
    ]
}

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
            other => Err(Error::Setting {
                name: "preset",
                value: format!("`{other}`"),
                reason: "is unknown: use tiny, small or paper".into(),
            }),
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

    /// Every parameter, in the order the reference registers them.
    pub fn param_specs(&self) -> Vec<ParamSpec> {
        let (k, cond) = (self.kernel_size, self.cond_dim());
        let d = self.step_embed_dim;
        let mut specs = linear("diffusion_step_encoder.1", d, 4 * d);
        specs.extend(linear("diffusion_step_encoder.3", 4 * d, d));
        let dims = self.all_dims();
        let levels = self.down_dims.len();
        for (i, pair) in dims.windows(2).enumerate() {
            let (di, dout) = (pair[0], pair[1]);
            let name = format!("down_modules.{i}");
            specs.extend(residual_specs(&format!("{name}.0"), di, dout, cond, k));
            specs.extend(residual_specs(&format!("{name}.1"), dout, dout, cond, k));
            if i + 1 < levels {
                specs.extend(conv1d(&format!("{name}.2.conv"), dout, dout, 3));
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
            specs.extend(upsample1d(&format!("{name}.2.conv"), di));
        }
        let start = self.down_dims[0];
        specs.extend(conv_block("final_conv.0", start, start, k));
        specs.extend(conv1d("final_conv.1", start, self.input_dim, 1));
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
    let mut specs = conv_block(&format!("{name}.blocks.0"), inputs, outputs, k);
    specs.extend(conv_block(&format!("{name}.blocks.1"), outputs, outputs, k));
    specs.extend(linear(&format!("{name}.cond_encoder.1"), cond, 2 * outputs));
    if inputs != outputs {
        specs.extend(conv1d(&format!("{name}.residual_conv"), inputs, outputs, 1));
    }
    specs
}

/// Where one parameter lives in the flat vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    /// First index.
    pub start: usize,
    /// Number of values.
    pub len: usize,
}

impl Slot {
    pub(crate) fn of<'a>(&self, values: &'a [f32]) -> &'a [f32] {
        &values[self.start..self.start + self.len]
    }

    pub(crate) fn of_mut<'a>(&self, values: &'a mut [f32]) -> &'a mut [f32] {
        &mut values[self.start..self.start + self.len]
    }

    /// Two disjoint slots of `values`, mutably.
    pub(crate) fn pair_mut(values: &mut [f32], a: Slot, b: Slot) -> (&mut [f32], &mut [f32]) {
        assert!(
            a.start + a.len <= b.start || b.start + b.len <= a.start,
            "slots overlap"
        );
        if a.start < b.start {
            let (low, high) = values.split_at_mut(b.start);
            (a.of_mut(low), &mut high[..b.len])
        } else {
            let (low, high) = values.split_at_mut(a.start);
            (&mut high[..a.len], b.of_mut(low))
        }
    }
}

/// The flat layout of a model's parameters: spec order, each parameter contiguous. Three-dimensional
/// weights (convolutions' `(C_out, C_in, K)`, the transposed convolution's `(C_in, C_out, K)`) are
/// kept as `(A, K, B)`, so that a convolution's weight is the matrix its tap-major windows
/// multiply; the others as torch lays them out. [`pack`] and [`unpack`]
/// convert.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamLayout {
    specs: Vec<ParamSpec>,
    slots: BTreeMap<String, Slot>,
    total: usize,
}

impl ParamLayout {
    /// The layout of `specs`, in their order.
    pub fn new(specs: Vec<ParamSpec>) -> ParamLayout {
        let mut slots = BTreeMap::new();
        let mut start = 0;
        for spec in &specs {
            let len = spec.shape.iter().product();
            slots.insert(spec.name.clone(), Slot { start, len });
            start += len;
        }
        ParamLayout {
            specs,
            slots,
            total: start,
        }
    }

    /// Total number of values.
    pub fn total(&self) -> usize {
        self.total
    }

    /// The parameters, in layout order.
    pub fn specs(&self) -> &[ParamSpec] {
        &self.specs
    }

    /// The slot of parameter `name`.
    pub fn slot(&self, name: &str) -> Result<Slot> {
        self.slots
            .get(name)
            .copied()
            .ok_or_else(|| Error::MissingParameter { name: name.into() })
    }

    /// Whether the layout has a parameter called `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.slots.contains_key(name)
    }
}

/// `spec`'s values in torch's layout to the flat layout's (3-D weights `(A, B, K)` become
/// `(A, K, B)`; see [`ParamLayout`]).
pub fn pack(spec: &ParamSpec, torch: &[f32]) -> Vec<f32> {
    match spec.shape[..] {
        [a, b, k] => swap_last_two(torch, a, b, k),
        _ => torch.to_vec(),
    }
}

/// The inverse of [`pack`].
pub fn unpack(spec: &ParamSpec, packed: &[f32]) -> Vec<f32> {
    match spec.shape[..] {
        [a, b, k] => swap_last_two(packed, a, k, b),
        _ => packed.to_vec(),
    }
}

/// `(A, B, C)` row-major to `(A, C, B)`.
fn swap_last_two(values: &[f32], a: usize, b: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0.0; values.len()];
    for i in 0..a {
        for j in 0..b {
            for k in 0..c {
                out[(i * c + k) * b + j] = values[(i * b + j) * c + k];
            }
        }
    }
    out
}

/// The sinusoidal embedding of the diffusion steps, sin half first (`f_i = exp(-i ln(10000) / (half -
/// 1))`), `timesteps.len() x dim` row-major.
pub fn step_embedding_values(timesteps: &[f32], dim: usize) -> Vec<f32> {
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
    fn pack_and_unpack_are_inverse() {
        let spec = ParamSpec {
            name: "w".into(),
            shape: vec![2, 3, 4],
            init: Init::Zeros,
        };
        let torch: Vec<f32> = (0..24).map(|v| v as f32).collect();
        let packed = pack(&spec, &torch);
        assert_eq!(
            packed[1], torch[4],
            "(A, K, B): the next value is the next input channel"
        );
        assert_eq!(unpack(&spec, &packed), torch);
    }
}
