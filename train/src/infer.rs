//! The U-Net's forward pass on plain `f32` buffers, for sampling: the same network as
//! [`crate::unet::Unet`] (same weights, same channels-last layout), without candle's per-op
//! dispatch, allocation and thread-pool cost, which dominate at the batch sizes of inference (one
//! observation, 16 steps). Each sample runs on one thread (samples in parallel), so results do not
//! depend on the thread count. Tested against the candle forward and the PyTorch goldens.

use rayon::prelude::*;

use crate::mish::mish;
use crate::unet::{step_embedding_values, UnetConfig};
use crate::weights::Weights;
use crate::{Error, Result};

/// GroupNorm's epsilon (torch's default).
const EPS: f64 = 1e-5;

/// `c (m x n) = a (m x k) b (k x n)`, all row-major, through gemm's runtime-dispatched SIMD kernels
/// on the calling thread.
#[allow(unsafe_code)]
fn matmul(a: &[f32], b: &[f32], c: &mut [f32], (m, k, n): (usize, usize, usize)) {
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "matmul operands smaller than {m}x{k} * {k}x{n}"
    );
    // SAFETY: the asserts above keep every index gemm forms (row-major, unit column stride, the
    // given row strides) inside the three slices; `c` is a unique borrow, so it aliases neither
    // `a` nor `b`; `read_dst` is false, so `c`'s old contents are never read.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

fn values(weights: &Weights, name: &str) -> Result<Vec<f32>> {
    Ok(weights.get(name)?.flatten_all()?.to_vec1::<f32>()?)
}

/// `(rows x cols)` row-major transposed to `(cols x rows)`.
fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; w.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

/// `x W^T + b`, the weight stored transposed (`inputs x outputs`).
#[derive(Debug, Clone)]
struct Dense {
    weight: Vec<f32>,
    bias: Vec<f32>,
    inputs: usize,
    outputs: usize,
}

impl Dense {
    fn new(weights: &Weights, name: &str) -> Result<Dense> {
        let w = weights.get(&format!("{name}.weight"))?;
        let (outputs, inputs) = w.dims2()?;
        Ok(Dense {
            weight: transpose(
                &values(weights, &format!("{name}.weight"))?,
                outputs,
                inputs,
            ),
            bias: values(weights, &format!("{name}.bias"))?,
            inputs,
            outputs,
        })
    }

    /// Applies the layer to `rows` rows of `inputs` values.
    fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut y = vec![0.0; rows * self.outputs];
        matmul(x, &self.weight, &mut y, (rows, self.inputs, self.outputs));
        add_bias(&mut y, &self.bias);
        y
    }
}

fn add_bias(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
    }
}

/// A "same"-padded convolution (stride 1 or 2) on `(L, C_in)`; weight as `(C_in * K, C_out)`.
#[derive(Debug, Clone)]
struct Conv {
    dense: Dense,
    kernel: usize,
    stride: usize,
}

impl Conv {
    fn new(weights: &Weights, name: &str, stride: usize) -> Result<Conv> {
        let w = weights.get(&format!("{name}.weight"))?;
        let (outputs, inputs, kernel) = w.dims3()?;
        let flat = values(weights, &format!("{name}.weight"))?;
        Ok(Conv {
            dense: Dense {
                weight: transpose(&flat, outputs, inputs * kernel),
                bias: values(weights, &format!("{name}.bias"))?,
                inputs: inputs * kernel,
                outputs,
            },
            kernel,
            stride,
        })
    }

    /// `(L, C_in)` to `(L / stride, C_out)`.
    fn forward(&self, x: &[f32], len: usize) -> Vec<f32> {
        let c = self.dense.inputs / self.kernel;
        let out_len = len / self.stride;
        if self.kernel == 1 {
            return self.dense.forward(x, len);
        }
        let pad = self.kernel / 2;
        // Channel-major columns: column `c * K + k` holds x[t * stride + k - pad][c].
        let mut cols = vec![0.0; out_len * c * self.kernel];
        for t in 0..out_len {
            let row = &mut cols[t * c * self.kernel..(t + 1) * c * self.kernel];
            for k in 0..self.kernel {
                let Some(src) = (t * self.stride + k).checked_sub(pad).filter(|s| *s < len) else {
                    continue;
                };
                for (ch, v) in x[src * c..(src + 1) * c].iter().enumerate() {
                    row[ch * self.kernel + k] = *v;
                }
            }
        }
        self.dense.forward(&cols, out_len)
    }
}

/// GroupNorm (statistics in f64, as the fused training op) followed by Mish, in place on `(L, C)`.
#[derive(Debug, Clone)]
struct NormMish {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    groups: usize,
}

impl NormMish {
    fn new(weights: &Weights, name: &str, groups: usize) -> Result<NormMish> {
        Ok(NormMish {
            gamma: values(weights, &format!("{name}.weight"))?,
            beta: values(weights, &format!("{name}.bias"))?,
            groups,
        })
    }

    fn apply(&self, x: &mut [f32]) {
        let c = self.gamma.len();
        let per = c / self.groups;
        let len = x.len() / c;
        for g in 0..self.groups {
            let channels = g * per..(g + 1) * per;
            let (mut sum, mut squares) = (0.0f64, 0.0f64);
            for t in 0..len {
                for v in &x[t * c + channels.start..t * c + channels.end] {
                    sum += *v as f64;
                    squares += (*v as f64) * (*v as f64);
                }
            }
            let count = (len * per) as f64;
            let mean = sum / count;
            let inv = 1.0 / ((squares / count - mean * mean).max(0.0) + EPS).sqrt();
            for t in 0..len {
                for ch in channels.clone() {
                    let v = &mut x[t * c + ch];
                    let normed = ((*v as f64 - mean) * inv) as f32;
                    *v = mish(normed * self.gamma[ch] + self.beta[ch]);
                }
            }
        }
    }
}

/// Conv1dBlock: conv, GroupNorm, Mish.
#[derive(Debug, Clone)]
struct Block {
    conv: Conv,
    norm: NormMish,
}

impl Block {
    fn new(weights: &Weights, name: &str, groups: usize) -> Result<Block> {
        Ok(Block {
            conv: Conv::new(weights, &format!("{name}.block.0"), 1)?,
            norm: NormMish::new(weights, &format!("{name}.block.1"), groups)?,
        })
    }

    fn forward(&self, x: &[f32], len: usize) -> Vec<f32> {
        let mut h = self.conv.forward(x, len);
        self.norm.apply(&mut h);
        h
    }
}

/// ConditionalResidualBlock1D: `block1(scale * block0(x) + bias) + residual(x)`.
#[derive(Debug, Clone)]
struct Residual {
    blocks: [Block; 2],
    film: Dense,
    residual: Option<Conv>,
}

impl Residual {
    fn new(weights: &Weights, name: &str, groups: usize) -> Result<Residual> {
        let residual = if weights.contains(&format!("{name}.residual_conv.weight")) {
            Some(Conv::new(weights, &format!("{name}.residual_conv"), 1)?)
        } else {
            None
        };
        Ok(Residual {
            blocks: [
                Block::new(weights, &format!("{name}.blocks.0"), groups)?,
                Block::new(weights, &format!("{name}.blocks.1"), groups)?,
            ],
            film: Dense::new(weights, &format!("{name}.cond_encoder.1"))?,
            residual,
        })
    }

    fn forward(&self, x: &[f32], len: usize, mish_cond: &[f32]) -> Vec<f32> {
        let mut h = self.blocks[0].forward(x, len);
        let film = self.film.forward(mish_cond, 1);
        let c = film.len() / 2;
        for row in h.chunks_exact_mut(c) {
            for (ch, v) in row.iter_mut().enumerate() {
                *v = *v * film[ch] + film[c + ch];
            }
        }
        let mut out = self.blocks[1].forward(&h, len);
        match &self.residual {
            Some(conv) => {
                let skip = conv.forward(x, len);
                out.iter_mut().zip(skip).for_each(|(o, s)| *o += s);
            }
            None => out.iter_mut().zip(x).for_each(|(o, s)| *o += s),
        }
        out
    }
}

/// The polyphase ConvTranspose1d(C, C, 4, 2, 1): `(L, C)` to `(2 L, C)`.
#[derive(Debug, Clone)]
struct Upsample {
    /// `(3 C, 2 C)`: rows for x[m-1], x[m], x[m+1]; columns for the even and odd outputs.
    blocks: Vec<f32>,
    bias: Vec<f32>,
}

impl Upsample {
    fn new(weights: &Weights, name: &str) -> Result<Upsample> {
        let w = weights.get(&format!("{name}.weight"))?;
        let (inputs, outputs, kernel) = w.dims3()?;
        let flat = values(weights, &format!("{name}.weight"))?;
        let tap = |i: usize, o: usize, k: usize| flat[(i * outputs + o) * kernel + k];
        let mut blocks = vec![0.0; 3 * inputs * 2 * outputs];
        for i in 0..inputs {
            for o in 0..outputs {
                let at = |row: usize, col: usize| row * 2 * outputs + col;
                blocks[at(i, o)] = tap(i, o, 3);
                blocks[at(inputs + i, o)] = tap(i, o, 1);
                blocks[at(inputs + i, outputs + o)] = tap(i, o, 2);
                blocks[at(2 * inputs + i, outputs + o)] = tap(i, o, 0);
            }
        }
        Ok(Upsample {
            blocks,
            bias: values(weights, &format!("{name}.bias"))?,
        })
    }

    fn forward(&self, x: &[f32], len: usize) -> Vec<f32> {
        let c = self.bias.len();
        let mut cols = vec![0.0; len * 3 * c];
        for m in 0..len {
            for (tap, src) in [m.checked_sub(1), Some(m), Some(m + 1).filter(|s| *s < len)]
                .into_iter()
                .enumerate()
            {
                if let Some(src) = src {
                    cols[(m * 3 + tap) * c..(m * 3 + tap + 1) * c]
                        .copy_from_slice(&x[src * c..(src + 1) * c]);
                }
            }
        }
        let mut y = vec![0.0; len * 2 * c];
        matmul(&cols, &self.blocks, &mut y, (len, 3 * c, 2 * c));
        add_bias(&mut y, &self.bias);
        y
    }
}

#[derive(Debug, Clone)]
struct Level {
    blocks: [Residual; 2],
    downsample: Option<Conv>,
    upsample: Option<Upsample>,
}

/// The U-Net bound to fixed weights for sampling.
#[derive(Debug, Clone)]
pub struct InferenceUnet {
    config: UnetConfig,
    step_encoder: [Dense; 2],
    down: Vec<Level>,
    mid: [Residual; 2],
    up: Vec<Level>,
    final_block: Block,
    final_conv: Conv,
}

impl InferenceUnet {
    /// Copies `weights` (the names of [`UnetConfig::param_specs`]) into the layout the pass uses.
    pub fn new(config: &UnetConfig, weights: &Weights) -> Result<InferenceUnet> {
        let g = config.groups;
        let levels = config.down_dims.len();
        let level = |name: String, down: bool, up: bool| -> Result<Level> {
            Ok(Level {
                blocks: [
                    Residual::new(weights, &format!("{name}.0"), g)?,
                    Residual::new(weights, &format!("{name}.1"), g)?,
                ],
                downsample: if down {
                    Some(Conv::new(weights, &format!("{name}.2.conv"), 2)?)
                } else {
                    None
                },
                upsample: if up {
                    Some(Upsample::new(weights, &format!("{name}.2.conv"))?)
                } else {
                    None
                },
            })
        };
        Ok(InferenceUnet {
            config: config.clone(),
            step_encoder: [
                Dense::new(weights, "diffusion_step_encoder.1")?,
                Dense::new(weights, "diffusion_step_encoder.3")?,
            ],
            down: (0..levels)
                .map(|i| level(format!("down_modules.{i}"), i + 1 < levels, false))
                .collect::<Result<_>>()?,
            mid: [
                Residual::new(weights, "mid_modules.0", g)?,
                Residual::new(weights, "mid_modules.1", g)?,
            ],
            up: (0..levels - 1)
                .map(|i| level(format!("up_modules.{i}"), false, true))
                .collect::<Result<_>>()?,
            final_block: Block::new(weights, "final_conv.0", g)?,
            final_conv: Conv::new(weights, "final_conv.1", 1)?,
        })
    }

    /// The network's configuration.
    pub fn config(&self) -> &UnetConfig {
        &self.config
    }

    /// The prediction for `n` samples (`n x horizon x input_dim`, row-major), each with its
    /// diffusion step and its row of `global_cond` (`n x global_cond_dim`).
    pub fn forward(
        &self,
        sample: &[f32],
        timesteps: &[f32],
        global_cond: &[f32],
        horizon: usize,
    ) -> Result<Vec<f32>> {
        let (d, width) = (self.config.input_dim, self.config.global_cond_dim);
        let n = timesteps.len();
        if sample.len() != n * horizon * d || global_cond.len() != n * width {
            return Err(Error::Invalid(format!(
                "U-Net input: {} sample values and {} condition values for {n} samples of {horizon} x {d} with {width} condition values",
                sample.len(),
                global_cond.len()
            )));
        }
        let outputs: Vec<Vec<f32>> = (0..n)
            .into_par_iter()
            .map(|i| {
                self.forward_one(
                    &sample[i * horizon * d..(i + 1) * horizon * d],
                    timesteps[i],
                    &global_cond[i * width..(i + 1) * width],
                    horizon,
                )
            })
            .collect();
        Ok(outputs.concat())
    }

    fn forward_one(&self, sample: &[f32], step: f32, cond: &[f32], horizon: usize) -> Vec<f32> {
        let embedding = step_embedding_values(&[step], self.config.step_embed_dim);
        let mut h = self.step_encoder[0].forward(&embedding, 1);
        h.iter_mut().for_each(|v| *v = mish(*v));
        let mut mish_cond = self.step_encoder[1].forward(&h, 1);
        mish_cond.extend_from_slice(cond);
        mish_cond.iter_mut().for_each(|v| *v = mish(*v));
        let mut x = sample.to_vec();
        let mut len = horizon;
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            x = level.blocks[0].forward(&x, len, &mish_cond);
            x = level.blocks[1].forward(&x, len, &mish_cond);
            skips.push((x.clone(), len));
            if let Some(down) = &level.downsample {
                x = down.forward(&x, len);
                len /= down.stride;
            }
        }
        for block in &self.mid {
            x = block.forward(&x, len, &mish_cond);
        }
        for level in &self.up {
            let Some((skip, _)) = skips.pop() else { break };
            let (a, b) = (x.len() / len, skip.len() / len);
            let mut joined = Vec::with_capacity(x.len() + skip.len());
            for t in 0..len {
                joined.extend_from_slice(&x[t * a..(t + 1) * a]);
                joined.extend_from_slice(&skip[t * b..(t + 1) * b]);
            }
            x = level.blocks[0].forward(&joined, len, &mish_cond);
            x = level.blocks[1].forward(&x, len, &mish_cond);
            if let Some(up) = &level.upsample {
                x = up.forward(&x, len);
                len *= 2;
            }
        }
        let x = self.final_block.forward(&x, len);
        self.final_conv.forward(&x, len)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use super::*;
    use crate::unet::{Preset, Unet};

    /// The plain pass equals the candle pass (the one training uses) on random weights and inputs.
    fn matches_candle(preset: Preset, n: usize) {
        let config = preset.config(2, 40);
        let mut weights = Weights::init(&config.param_specs(), 7).expect("init");
        // Random GroupNorm affine terms too (they start at 1 and 0).
        let mut rng = dpdata_schemas::rng::Rng::new(3);
        weights = Weights::from_map(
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
        let sample: Vec<f32> = (0..n * 16 * 2)
            .map(|_| rng.range(-2.0, 2.0) as f32)
            .collect();
        let cond: Vec<f32> = (0..n * 40).map(|_| rng.range(-1.0, 1.0) as f32).collect();
        let steps: Vec<f32> = (0..n).map(|i| (i * 37 % 100) as f32).collect();
        let candle = Unet::new(&config, &weights)
            .and_then(|u| {
                u.forward(
                    &Tensor::from_slice(&sample, (n, 16, 2), &Device::Cpu)?,
                    &steps,
                    &Tensor::from_slice(&cond, (n, 40), &Device::Cpu)?,
                )
            })
            .and_then(|t| Ok(t.flatten_all()?.to_vec1::<f32>()?))
            .expect("candle forward");
        let plain = InferenceUnet::new(&config, &weights)
            .and_then(|u| u.forward(&sample, &steps, &cond, 16))
            .expect("plain forward");
        let diff: f64 = candle
            .iter()
            .zip(&plain)
            .map(|(a, b)| f64::from(a - b).powi(2))
            .sum();
        let norm: f64 = candle.iter().map(|a| f64::from(*a).powi(2)).sum();
        let error = (diff / norm).sqrt();
        assert!(error < 1e-5, "{preset:?}: relative L2 {error}");
    }

    #[test]
    fn plain_forward_matches_the_candle_forward() {
        matches_candle(Preset::Tiny, 3);
        matches_candle(Preset::Small, 2);
    }

    #[test]
    fn bad_input_sizes_are_an_error() {
        let config = Preset::Tiny.config(2, 40);
        let weights = Weights::init(&config.param_specs(), 0).expect("init");
        let unet = InferenceUnet::new(&config, &weights).expect("unet");
        let err = unet
            .forward(&[0.0; 31], &[0.0], &[0.0; 40], 16)
            .expect_err("short sample");
        assert!(err.to_string().contains("31 sample values"), "{err}");
    }
}
