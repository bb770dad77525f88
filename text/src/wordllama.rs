//! wordllama's static embeddings: one row per Llama-2 token, an instruction's vector the mean of its
//! tokens' rows (tokenized without special tokens).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use crate::{Error, Result};

const NAME: &str = "embedding.weight";
const DIM: usize = 256;

/// The token table of `path` (`[vocab, 256]`, stored as F16), as F32.
pub fn table(tensors: &HashMap<String, Tensor>, path: &Path) -> Result<Tensor> {
    let table = tensors.get(NAME).ok_or_else(|| Error::Weights {
        path: path.to_path_buf(),
        message: format!("no tensor `{NAME}`"),
    })?;
    if table.dims().len() != 2 || table.dims()[1] != DIM || table.dims()[0] == 0 {
        return Err(Error::Weights {
            path: path.to_path_buf(),
            message: format!(
                "`{NAME}` has shape {:?}, expected [vocab, {DIM}]",
                table.dims()
            ),
        });
    }
    Ok(table.to_dtype(DType::F32)?)
}

/// The mean row of `ids` (ids past the table are clamped to its last row, as wordllama does).
pub fn mean(table: &Tensor, ids: &[u32]) -> Result<Vec<f32>> {
    let last = table.dim(0)? as u32 - 1;
    let ids: Vec<u32> = ids.iter().map(|&i| i.min(last)).collect();
    let ids = Tensor::from_vec(ids.clone(), ids.len(), &Device::Cpu)?;
    Ok(table.index_select(&ids, 0)?.mean(0)?.to_vec1::<f32>()?)
}
