//! Parameters and where they live: each parameter's spec (torch name, shape, init), the flat
//! layout the fast network trains on ([`ParamLayout`]) and the conversion between torch's layout
//! and the flat one ([`pack`], [`unpack`]).

use std::collections::BTreeMap;

use crate::error::{Error, Result};

/// How a parameter starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// Uniform in `±1/sqrt(fan_in)` (torch's default for Conv1d, ConvTranspose1d and Linear).
    Uniform {
        /// Inputs feeding one output.
        fan_in: usize,
    },
    /// Normal with mean 0 and this deviation (torchvision's Kaiming init of ResNet's convolutions).
    Normal {
        /// The standard deviation.
        std: f64,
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

impl ParamSpec {
    /// The number of values of `specs` together.
    pub fn count(specs: &[ParamSpec]) -> usize {
        specs
            .iter()
            .map(|s| s.shape.iter().product::<usize>())
            .sum()
    }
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
/// kept as `(A, K, B)`, and 2-D convolutions' `(C_out, C_in, K, K)` as `(C_out, K, K, C_in)`, so
/// that a convolution's weight is the matrix its tap-major windows multiply; the others as torch
/// lays them out. [`pack`] and [`unpack`]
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
}

/// `spec`'s values in torch's layout to the flat layout's (3-D weights `(A, B, K)` become
/// `(A, K, B)`, 4-D ones `(A, B, K, K)` `(A, K, K, B)`; see [`ParamLayout`]).
pub fn pack(spec: &ParamSpec, torch: &[f32]) -> Vec<f32> {
    match spec.shape[..] {
        [a, b, k] => swap_last_two(torch, a, b, k),
        [a, b, kh, kw] => swap_last_two(torch, a, b, kh * kw),
        _ => torch.to_vec(),
    }
}

/// The inverse of [`pack`].
pub fn unpack(spec: &ParamSpec, packed: &[f32]) -> Vec<f32> {
    match spec.shape[..] {
        [a, b, k] => swap_last_two(packed, a, k, b),
        [a, b, kh, kw] => swap_last_two(packed, a, kh * kw, b),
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let image = ParamSpec {
            name: "w2".into(),
            shape: vec![2, 3, 2, 2],
            init: Init::Zeros,
        };
        let torch: Vec<f32> = (0..24).map(|v| v as f32).collect();
        let packed = pack(&image, &torch);
        assert_eq!(
            &packed[..4],
            &[0.0, 4.0, 8.0, 1.0],
            "(C_out, K, K, C_in): the channels of a tap are contiguous"
        );
        assert_eq!(unpack(&image, &packed), torch);
    }
}
