//! all-MiniLM-L6-v2's forward pass: a 6-layer BERT (hidden 384, 12 heads, GELU MLP of 1536) over
//! one instruction's tokens, mean-pooled. There is no padding, so every token is pooled.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, D};

use crate::{Error, Result};

const HIDDEN: usize = 384;
const HEADS: usize = 12;
const LAYERS: usize = 6;
const INTERMEDIATE: usize = 1536;
const POSITIONS: usize = 512;
const LAYER_NORM_EPS: f64 = 1e-12;

/// A linear layer in PyTorch's layout: `y = x W^T + b`, with `W^T` kept transposed for the product.
struct Linear {
    weight_t: Tensor,
    bias: Tensor,
}

impl Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.matmul(&self.weight_t)?.broadcast_add(&self.bias)?)
    }
}

struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
}

impl LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let variance = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(variance + LAYER_NORM_EPS)?.sqrt()?)?;
        Ok(normed
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)?)
    }
}

struct Layer {
    query: Linear,
    key: Linear,
    value: Linear,
    attention_out: Linear,
    attention_norm: LayerNorm,
    intermediate: Linear,
    output: Linear,
    output_norm: LayerNorm,
}

impl Layer {
    fn forward(&self, h: &Tensor) -> Result<Tensor> {
        let n = h.dim(0)?;
        let head = HIDDEN / HEADS;
        // [n, hidden] -> [heads, n, head]
        let split = |t: Tensor| -> Result<Tensor> {
            Ok(t.reshape((n, HEADS, head))?.transpose(0, 1)?.contiguous()?)
        };
        let q = split(self.query.forward(h)?)?;
        let k = split(self.key.forward(h)?)?;
        let v = split(self.value.forward(h)?)?;
        let scores = (q.matmul(&k.transpose(1, 2)?.contiguous()?)? / (head as f64).sqrt())?;
        let shifted = scores
            .broadcast_sub(&scores.max_keepdim(D::Minus1)?)?
            .exp()?;
        let weights = shifted.broadcast_div(&shifted.sum_keepdim(D::Minus1)?)?;
        let context = weights
            .matmul(&v)?
            .transpose(0, 1)?
            .contiguous()?
            .reshape((n, HIDDEN))?;
        let h = self
            .attention_norm
            .forward(&(self.attention_out.forward(&context)? + h)?)?;
        let inner = self.intermediate.forward(&h)?.gelu_erf()?;
        self.output_norm
            .forward(&(self.output.forward(&inner)? + &h)?)
    }
}

/// The loaded network.
pub struct MiniLm {
    word: Tensor,
    position: Tensor,
    token_type: Tensor,
    embedding_norm: LayerNorm,
    layers: Vec<Layer>,
}

impl MiniLm {
    /// The network from the tensors of `path` (`model.safetensors`), each checked for its shape.
    pub fn from_tensors(tensors: &HashMap<String, Tensor>, path: &Path) -> Result<MiniLm> {
        let tensor = |name: &str| -> Result<Tensor> {
            let t = tensors.get(name).ok_or_else(|| Error::Weights {
                path: path.to_path_buf(),
                message: format!("no tensor `{name}`"),
            })?;
            Ok(t.to_dtype(DType::F32)?)
        };
        let get = |name: &str, shape: &[usize]| -> Result<Tensor> {
            let t = tensor(name)?;
            if t.dims() != shape {
                return Err(Error::Weights {
                    path: path.to_path_buf(),
                    message: format!("`{name}` has shape {:?}, expected {shape:?}", t.dims()),
                });
            }
            Ok(t)
        };
        let linear = |name: &str, out: usize, input: usize| -> Result<Linear> {
            Ok(Linear {
                weight_t: get(&format!("{name}.weight"), &[out, input])?
                    .t()?
                    .contiguous()?,
                bias: get(&format!("{name}.bias"), &[out])?,
            })
        };
        let norm = |name: &str| -> Result<LayerNorm> {
            Ok(LayerNorm {
                weight: get(&format!("{name}.weight"), &[HIDDEN])?,
                bias: get(&format!("{name}.bias"), &[HIDDEN])?,
            })
        };
        let layers = (0..LAYERS)
            .map(|i| {
                let p = format!("encoder.layer.{i}");
                Ok(Layer {
                    query: linear(&format!("{p}.attention.self.query"), HIDDEN, HIDDEN)?,
                    key: linear(&format!("{p}.attention.self.key"), HIDDEN, HIDDEN)?,
                    value: linear(&format!("{p}.attention.self.value"), HIDDEN, HIDDEN)?,
                    attention_out: linear(&format!("{p}.attention.output.dense"), HIDDEN, HIDDEN)?,
                    attention_norm: norm(&format!("{p}.attention.output.LayerNorm"))?,
                    intermediate: linear(&format!("{p}.intermediate.dense"), INTERMEDIATE, HIDDEN)?,
                    output: linear(&format!("{p}.output.dense"), HIDDEN, INTERMEDIATE)?,
                    output_norm: norm(&format!("{p}.output.LayerNorm"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let word = tensor("embeddings.word_embeddings.weight")?;
        if word.dims().len() != 2 || word.dim(1)? != HIDDEN {
            return Err(Error::Weights {
                path: path.to_path_buf(),
                message: format!(
                    "`embeddings.word_embeddings.weight` has shape {:?}, expected [vocab, {HIDDEN}]",
                    word.dims()
                ),
            });
        }
        Ok(MiniLm {
            word,
            position: get(
                "embeddings.position_embeddings.weight",
                &[POSITIONS, HIDDEN],
            )?,
            token_type: get("embeddings.token_type_embeddings.weight", &[2, HIDDEN])?,
            embedding_norm: norm("embeddings.LayerNorm")?,
            layers,
        })
    }

    /// The mean of the last layer's token states for `ids` (at most 512 tokens).
    pub fn forward(&self, ids: &[u32]) -> Result<Vec<f32>> {
        let n = ids.len().min(POSITIONS);
        let vocab = self.word.dim(0)? as u32;
        let ids: Vec<u32> = ids[..n].iter().map(|&i| i.min(vocab - 1)).collect();
        let ids = Tensor::from_vec(ids, n, &Device::Cpu)?;
        let embedded = self
            .word
            .index_select(&ids, 0)?
            .add(&self.position.narrow(0, 0, n)?)?
            .broadcast_add(&self.token_type.get(0)?)?;
        let mut h = self.embedding_norm.forward(&embedded)?;
        for layer in &self.layers {
            h = layer.forward(&h)?;
        }
        Ok(h.mean(0)?.to_vec1::<f32>()?)
    }
}
