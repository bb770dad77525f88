//! The numeric backend of the plain-buffer networks: every `unsafe` of the trainer lives here.
//! Matrix products (`matmul`, over `blas` or gemm), bias sums (`bias`), im2col for sequences
//! (`im2col`) and frames (`im2col_2d`), activations, GroupNorm, the SIMD dispatch (`simd`) and the
//! allocator (`heap`). Every reduction runs in a fixed order (per-sample partials summed in batch
//! order; products split only their output between threads), so results do not depend on the
//! thread count.

pub(crate) mod activation;
pub(crate) mod bias;
pub(crate) mod blas;
pub(crate) mod group_norm;
pub(crate) mod heap;
pub(crate) mod im2col;
pub(crate) mod im2col_2d;
pub(crate) mod matmul;
pub(crate) mod simd;

/// About the fewest values one task of a per-sample parallel loop covers: below this, handing a
/// task to another thread costs more than it saves.
const TASK_VALUES: usize = 1 << 16;

/// How many sequences of `sample_len` values one task of a per-sample parallel loop takes (for
/// `with_min_len`).
pub(crate) fn samples_per_task(sample_len: usize) -> usize {
    (TASK_VALUES / sample_len.max(1)).max(1)
}

/// `n` seeded values in [-1, 1), the kernels' tests' inputs.
#[cfg(test)]
pub(crate) fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = dpdata_core::rng::Rng::new(seed);
    (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect()
}
