//! Named parameter tensors: torch-compatible names, seeded initialisation, safetensors files.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use dpdata_core::rng::Rng;

use crate::error::{Error, Result};
use crate::nn::spec::{Init, ParamLayout, ParamSpec};

/// A model's parameters by name, ordered (so every walk over them is deterministic).
#[derive(Debug, Clone)]
pub struct Weights {
    tensors: BTreeMap<String, Tensor>,
}

impl Weights {
    /// Fresh parameters for `specs`, drawn from `seed` in spec order.
    pub fn init(specs: &[ParamSpec], seed: u64) -> Result<Weights> {
        let mut rng = Rng::new(seed);
        let mut tensors = BTreeMap::new();
        for spec in specs {
            let n: usize = spec.shape.iter().product();
            let values: Vec<f32> = match spec.init {
                Init::Uniform { fan_in } => {
                    let bound = 1.0 / (fan_in as f64).sqrt();
                    (0..n).map(|_| rng.range(-bound, bound) as f32).collect()
                }
                Init::Normal { std } => (0..n).map(|_| (rng.normal() * std) as f32).collect(),
                Init::Ones => vec![1.0; n],
                Init::Zeros => vec![0.0; n],
            };
            let tensor = Tensor::from_vec(values, spec.shape.as_slice(), &Device::Cpu)?;
            tensors.insert(spec.name.clone(), tensor);
        }
        Ok(Weights { tensors })
    }

    /// Wraps tensors read elsewhere.
    pub fn from_map(tensors: BTreeMap<String, Tensor>) -> Weights {
        Weights { tensors }
    }

    /// Reads a safetensors file and checks it holds exactly `specs` with their shapes.
    pub fn load(path: &Path, specs: &[ParamSpec]) -> Result<Weights> {
        let loaded = candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| Error::checkpoint(path, e.to_string()))?;
        let mut tensors = BTreeMap::new();
        for spec in specs {
            let tensor = loaded.get(&spec.name).ok_or_else(|| {
                Error::checkpoint(
                    path,
                    format!(
                        "no tensor `{}` (the checkpoint is for another model config)",
                        spec.name
                    ),
                )
            })?;
            if tensor.dims() != spec.shape.as_slice() {
                return Err(Error::checkpoint(
                    path,
                    format!(
                        "`{}` has shape {:?}, the model needs {:?}",
                        spec.name,
                        tensor.dims(),
                        spec.shape
                    ),
                ));
            }
            tensors.insert(spec.name.clone(), tensor.to_dtype(DType::F32)?);
        }
        Ok(Weights { tensors })
    }

    /// Writes every tensor to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let map: HashMap<String, Tensor> = self
            .tensors
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        candle_core::safetensors::save(&map, path)
            .map_err(|e| Error::checkpoint(path, e.to_string()))
    }

    /// The tensor called `name`.
    pub fn get(&self, name: &str) -> Result<Tensor> {
        self.tensors
            .get(name)
            .cloned()
            .ok_or_else(|| Error::MissingParameter { name: name.into() })
    }

    /// Names and tensors in name order.
    pub fn iter(&self) -> impl Iterator<Item = (&String, &Tensor)> {
        self.tensors.iter()
    }

    /// Total number of values.
    pub fn count(&self) -> usize {
        self.tensors.values().map(Tensor::elem_count).sum()
    }

    /// Trainable copies: every tensor becomes a [`Var`], returned in name order beside weights that
    /// share their storage (so an optimizer step on the vars is what the model sees).
    pub fn to_vars(&self) -> Result<(Weights, Vec<(String, Var)>)> {
        let mut vars = Vec::with_capacity(self.tensors.len());
        let mut tensors = BTreeMap::new();
        for (name, tensor) in &self.tensors {
            let var = Var::from_tensor(&tensor.copy()?)?;
            tensors.insert(name.clone(), var.as_tensor().clone());
            vars.push((name.clone(), var));
        }
        Ok((Weights { tensors }, vars))
    }

    /// The values of every parameter of `layout`, concatenated in its order and packed as it keeps
    /// them (shapes checked).
    pub fn flatten(&self, layout: &ParamLayout) -> Result<Vec<f32>> {
        let mut flat = Vec::with_capacity(layout.total());
        for spec in layout.specs() {
            let tensor = self.get(&spec.name)?;
            if tensor.dims() != spec.shape.as_slice() {
                return Err(Error::ParameterShape {
                    name: spec.name.clone(),
                    got: tensor.dims().to_vec(),
                    expected: spec.shape.clone(),
                });
            }
            flat.extend(crate::nn::spec::pack(
                spec,
                &tensor.flatten_all()?.to_vec1::<f32>()?,
            ));
        }
        Ok(flat)
    }

    /// Tensors named by `layout` over `flat` (the inverse of [`Weights::flatten`]), each name
    /// prefixed with `prefix`.
    pub fn from_flat(layout: &ParamLayout, flat: &[f32], prefix: &str) -> Result<Weights> {
        if flat.len() != layout.total() {
            return Err(Error::Shape {
                what: "weights".into(),
                unit: "parameter",
                got: flat.len(),
                expected: layout.total(),
            });
        }
        let mut tensors = BTreeMap::new();
        for spec in layout.specs() {
            let slot = layout.slot(&spec.name)?;
            let values = crate::nn::spec::unpack(spec, &flat[slot.start..slot.start + slot.len]);
            let tensor = Tensor::from_vec(values, spec.shape.as_slice(), &Device::Cpu)?;
            tensors.insert(format!("{prefix}{}", spec.name), tensor);
        }
        Ok(Weights { tensors })
    }
}
