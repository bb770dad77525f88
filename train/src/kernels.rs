//! The numeric kernels of the plain-buffer U-Net (`net.rs`): strided matrix products through gemm,
//! im2col and its adjoint col2im for channels-last `(B, L, C)` sequences, bias sums, and GroupNorm
//! fused with its activation (Mish, ReLU or none: [`Activation`]), forward and backward.
//!
//! Every reduction runs in a fixed order (per-sample partials summed in batch order; gemm splits
//! only its output between threads), so results do not depend on the thread count.

use std::marker::PhantomData;
use std::mem::MaybeUninit;

use rayon::prelude::*;

use crate::blas::{Blas, Operand};
use crate::simd::{vectorized, Kernel};

/// About the fewest values one task of a per-sample parallel loop covers: below this, handing a
/// task to another thread costs more than it saves.
const TASK_VALUES: usize = 1 << 16;

/// How many sequences of `sample_len` values one task of a per-sample parallel loop takes (for
/// `with_min_len`).
pub(crate) fn samples_per_task(sample_len: usize) -> usize {
    (TASK_VALUES / sample_len.max(1)).max(1)
}

/// GroupNorm's epsilon (torch's default).
const EPS: f64 = 1e-5;

/// A read-only matrix view: `rows x cols` at `data[r * row_stride + c * col_stride]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> Mat<'a> {
    /// `data` as a row-major `rows x cols` matrix.
    pub(crate) fn new(data: &'a [f32], rows: usize, cols: usize) -> Mat<'a> {
        assert!(
            data.len() >= rows * cols,
            "a {rows}x{cols} matrix needs {} values, got {}",
            rows * cols,
            data.len()
        );
        Mat {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transposed view (no copy).
    pub(crate) fn t(self) -> Mat<'a> {
        Mat {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }

    /// The view as a BLAS operand, if it is row-major or a transposed row-major matrix.
    fn operand(&self) -> Option<Operand> {
        let data = self.data.as_ptr();
        if self.col_stride == 1 {
            Some(Operand {
                data,
                trans: false,
                ld: self.row_stride.max(self.cols).max(1),
            })
        } else if self.row_stride == 1 {
            Some(Operand {
                data,
                trans: true,
                ld: self.col_stride.max(self.rows).max(1),
            })
        } else {
            None
        }
    }

    /// Rows `range` of the view.
    fn rows(self, range: std::ops::Range<usize>) -> Mat<'a> {
        Mat {
            data: &self.data[range.start * self.row_stride..],
            rows: range.len(),
            ..self
        }
    }

    /// Columns `range` of the view.
    fn cols(self, range: std::ops::Range<usize>) -> Mat<'a> {
        Mat {
            data: &self.data[range.start * self.col_stride..],
            cols: range.len(),
            ..self
        }
    }

    /// Index of the last element plus one (what the view may touch).
    fn extent(&self) -> usize {
        if self.rows == 0 || self.cols == 0 {
            return 0;
        }
        (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride + 1
    }
}

/// A product is cut into parts of about this many multiply-adds (at most [`MAX_PARTS`]), which
/// rayon's threads share: large enough that packing the operands again per part costs little.
pub(crate) const PART_WORK: usize = 1 << 23;
/// The most parts a product is cut into.
const MAX_PARTS: usize = 4;
/// Parts are cut at multiples of this many rows or columns (the kernels' register tiles).
const PART_ALIGN: usize = 16;

/// `c = a b` (or `c += a b` with `accumulate`), `c` row-major `a.rows x b.cols`: through OpenBLAS
/// when the machine has it ([`Blas`]), else gemm's runtime-dispatched SIMD kernels.
///
/// A large product is cut along the longer side of `c` into parts that rayon's threads compute,
/// each one single-threaded library call. How it is cut depends only on the shapes, never on the
/// thread count, so neither do the results.
pub(crate) fn matmul(c: &mut [f32], a: Mat, b: Mat, accumulate: bool) {
    matmul_on(Backend::preferred(), c, a, b, accumulate);
}

/// [`matmul`] for a weight's gradient in an image encoder (`C_out x K^2 C_in` summed over every
/// output position of a batch of frames, a reduction many times longer than the output): cut along
/// the reduction when it is at least [`DEEP`] times the output's longer side ([`deep_product`]),
/// else as [`matmul`]. Only the encoders call it, so the U-Net's products (and its trainings) are
/// untouched.
#[allow(unsafe_code)]
pub(crate) fn matmul_deep(c: &mut [f32], a: Mat, b: Mat, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if k < DEEP * m.max(n) || m == 0 || n == 0 {
        matmul(c, a, b, accumulate);
        return;
    }
    assert_eq!(b.rows, k, "matmul of {m}x{k} by {}x{n}", b.rows);
    assert!(
        c.len() >= m * n && a.data.len() >= a.extent() && b.data.len() >= b.extent(),
        "matmul of {m}x{k} by {k}x{n}: a buffer is too small"
    );
    // SAFETY: `c` holds the `m x n` values and is a unique borrow; the operands were checked.
    unsafe { deep_product(Backend::preferred(), c.as_mut_ptr(), a, b, accumulate) }
}

/// A product whose reduction is this many times longer than its output's longer side is cut along
/// the reduction by [`matmul_deep`].
const DEEP: usize = 4;

/// A deep product: the reduction cut into parts (by shape alone), each part's product into a
/// buffer of its own on rayon's threads, then the buffers added into `c` in part order. Cutting
/// the output instead would pack the long operands once per part.
///
/// # Safety
/// As for [`matmul_into`].
#[allow(unsafe_code)]
unsafe fn deep_product(backend: Backend, c: *mut f32, a: Mat, b: Mat, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let parts = (m * n * k / PART_WORK)
        .clamp(1, MAX_PARTS)
        .min(k.div_ceil(PART_ALIGN));
    let step = k.div_ceil(parts).next_multiple_of(PART_ALIGN);
    let partials: Vec<Vec<f32>> = (0..k.div_ceil(step))
        .into_par_iter()
        .map(|part| {
            let range = part * step..((part + 1) * step).min(k);
            let mut partial = vec![0.0; m * n];
            let out = Out {
                data: partial.as_mut_ptr(),
                ld: n,
            };
            // SAFETY: `partial` holds the `m x n` values and is this part's own.
            unsafe { part_product(backend, out, a.cols(range.clone()), b.rows(range), false) };
            partial
        })
        .collect();
    // SAFETY: `c` holds `m x n` values (the caller's contract), initialized if `accumulate`.
    let c = std::slice::from_raw_parts_mut(c, m * n);
    for (i, partial) in partials.iter().enumerate() {
        if i == 0 && !accumulate {
            c.copy_from_slice(partial);
        } else {
            add_into(c, partial);
        }
    }
}

/// Which library computes the parts of a product.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Backend {
    /// OpenBLAS when it is installed and both operands have a unit stride (else gemm).
    OpenBlas,
    /// gemm's kernels.
    Gemm,
}

impl Backend {
    /// OpenBLAS when the machine has it, else gemm.
    fn preferred() -> Backend {
        if Blas::get().is_some() {
            Backend::OpenBlas
        } else {
            Backend::Gemm
        }
    }
}

/// [`matmul`] through `backend`.
#[allow(unsafe_code)]
pub(crate) fn matmul_on(backend: Backend, c: &mut [f32], a: Mat, b: Mat, accumulate: bool) {
    assert!(
        c.len() >= a.rows * b.cols,
        "matmul output smaller than {}x{}",
        a.rows,
        b.cols
    );
    // SAFETY: `c` holds the `a.rows x b.cols` values and is a unique borrow.
    unsafe { matmul_into(backend, c.as_mut_ptr(), a, b, accumulate) }
}

/// `a b` as a new row-major `a.rows x b.cols` matrix ([`matmul`] into memory it never zeroes
/// first: the product writes every value).
#[allow(unsafe_code)]
pub(crate) fn product(a: Mat, b: Mat) -> Vec<f32> {
    let len = a.rows * b.cols;
    let mut c = Vec::with_capacity(len);
    // SAFETY: `c` has room for the `len` values, which the product writes, none of them read
    // (`accumulate` false); after that they are initialized.
    unsafe {
        matmul_into(Backend::preferred(), c.as_mut_ptr(), a, b, false);
        c.set_len(len);
    }
    c
}

/// [`matmul`] into `c`.
///
/// # Safety
/// `c` must point to `a.rows x b.cols` writable values (initialized if `accumulate`) that alias
/// neither operand and that nothing else touches meanwhile.
#[allow(unsafe_code)]
unsafe fn matmul_into(backend: Backend, c: *mut f32, a: Mat, b: Mat, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "matmul of {m}x{k} by {}x{n}", b.rows);
    assert!(
        a.data.len() >= a.extent() && b.data.len() >= b.extent(),
        "matmul operands smaller than {m}x{k} * {k}x{n}"
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c.write_bytes(0, m * n);
        }
        return;
    }
    let long_side = m.max(n);
    let parts = (m * n * k / PART_WORK)
        .clamp(1, MAX_PARTS)
        .min(long_side.div_ceil(PART_ALIGN));
    let out = Out { data: c, ld: n };
    if parts == 1 {
        part_product(backend, out, a, b, accumulate);
        return;
    }
    let step = long_side.div_ceil(parts).next_multiple_of(PART_ALIGN);
    let by_rows = m >= n;
    (0..long_side.div_ceil(step))
        .into_par_iter()
        .for_each(|part| {
            let range = part * step..((part + 1) * step).min(long_side);
            // SAFETY: as for the whole product; the parts write disjoint rows (or columns) of `c`.
            unsafe {
                if by_rows {
                    let c = out.offset(range.start * n);
                    part_product(backend, c, a.rows(range), b, accumulate);
                } else {
                    part_product(
                        backend,
                        out.offset(range.start),
                        a,
                        b.cols(range),
                        accumulate,
                    );
                }
            }
        });
}

/// Where a product writes: row-major with leading dimension `ld`.
#[derive(Debug, Clone, Copy)]
struct Out {
    data: *mut f32,
    ld: usize,
}

// SAFETY: an `Out` is only handed to parts of one product that write disjoint elements.
#[allow(unsafe_code)]
unsafe impl Send for Out {}
#[allow(unsafe_code)]
unsafe impl Sync for Out {}

impl Out {
    /// # Safety
    /// `offset` must stay inside the matrix.
    #[allow(unsafe_code)]
    unsafe fn offset(self, offset: usize) -> Out {
        Out {
            data: self.data.add(offset),
            ..self
        }
    }
}

/// One single-threaded product into `c`.
///
/// # Safety
/// `c` must point to `a.rows x b.cols` writable values (leading dimension `c.ld`) that alias
/// neither operand and that no one else touches meanwhile.
#[allow(unsafe_code)]
unsafe fn part_product(backend: Backend, c: Out, a: Mat, b: Mat, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let blas = Blas::get().filter(|_| backend == Backend::OpenBlas);
    if let (Some(blas), Some(lhs), Some(rhs)) = (blas, a.operand(), b.operand()) {
        let beta = if accumulate { 1.0 } else { 0.0 };
        blas.sgemm((m, k, n), lhs, rhs, beta, c.data, c.ld);
        return;
    }
    // Without `accumulate`, `read_dst` is false and `c`'s old contents are never read.
    gemm::gemm(
        m,
        n,
        k,
        c.data,
        1,
        c.ld as isize,
        accumulate,
        a.data.as_ptr(),
        a.col_stride as isize,
        a.row_stride as isize,
        b.data.as_ptr(),
        b.col_stride as isize,
        b.row_stride as isize,
        1.0,
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::None,
    )
}

/// Adds `bias` to every row of `y` (rows of `bias.len()` values).
pub(crate) fn add_bias(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
    }
}

/// Adds `values` to `target`, element by element.
pub(crate) fn add_into(target: &mut [f32], values: &[f32]) {
    target.iter_mut().zip(values).for_each(|(t, v)| *t += v);
}

/// Adds the column sums of `dy` (rows of `grad.len()` values) to `grad`, in row order.
pub(crate) fn add_bias_grad(grad: &mut [f32], dy: &[f32]) {
    for row in dy.chunks_exact(grad.len()) {
        grad.iter_mut().zip(row).for_each(|(g, d)| *g += d);
    }
}

/// The windows of a "same"-padded 1-D convolution over a channels-last `(B, L, C)` sequence, one
/// row per output position with column `k * C + c` holding tap `k` of channel `c` (so a row is `K`
/// contiguous copies of input rows).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Windows {
    pub(crate) batch: usize,
    pub(crate) len: usize,
    pub(crate) channels: usize,
    pub(crate) kernel: usize,
    pub(crate) pad: usize,
    pub(crate) stride: usize,
}

impl Windows {
    /// Output positions per sequence.
    pub(crate) fn out_len(&self) -> usize {
        (self.len + 2 * self.pad - self.kernel) / self.stride + 1
    }

    fn width(&self) -> usize {
        self.channels * self.kernel
    }

    /// The input position tap `k` of output `t` reads, if inside the sequence.
    fn source(&self, t: usize, k: usize) -> Option<usize> {
        (t * self.stride + k)
            .checked_sub(self.pad)
            .filter(|s| *s < self.len)
    }

    /// im2col: `(B * L_out, C * K)` rows, zeros where a window leaves the sequence.
    #[allow(unsafe_code)]
    pub(crate) fn gather(&self, x: &[f32]) -> Vec<f32> {
        let (c, out_len, width) = (self.channels, self.out_len(), self.width());
        assert_eq!(x.len(), self.batch * self.len * c, "im2col input size");
        let total = self.batch * out_len * width;
        let mut cols = Vec::with_capacity(total);
        cols.spare_capacity_mut()[..total]
            .par_chunks_mut(out_len * width)
            .with_min_len(samples_per_task(out_len * width))
            .enumerate()
            .for_each(|(b, block)| {
                let xb = &x[b * self.len * c..(b + 1) * self.len * c];
                for (t, row) in block.chunks_exact_mut(width).enumerate() {
                    for (k, tap) in row.chunks_exact_mut(c).enumerate() {
                        match self.source(t, k) {
                            Some(src) => {
                                let values = &xb[src * c..(src + 1) * c];
                                for (slot, v) in tap.iter_mut().zip(values) {
                                    slot.write(*v);
                                }
                            }
                            None => {
                                tap.fill(MaybeUninit::new(0.0));
                            }
                        }
                    }
                }
            });
        // SAFETY: every tap of every row was written above.
        unsafe { cols.set_len(total) };
        cols
    }

    /// col2im, the adjoint of [`Windows::gather`]: sums each column back onto the input position it
    /// came from, giving `(B, L, C)`.
    pub(crate) fn scatter(&self, cols: &[f32]) -> Vec<f32> {
        let (c, out_len, width) = (self.channels, self.out_len(), self.width());
        assert_eq!(
            cols.len(),
            self.batch * out_len * width,
            "col2im input size"
        );
        let mut x = vec![0.0; self.batch * self.len * c];
        x.par_chunks_mut(self.len * c)
            .with_min_len(samples_per_task(self.len * c))
            .enumerate()
            .for_each(|(b, xb)| {
                let block = &cols[b * out_len * width..(b + 1) * out_len * width];
                for (t, row) in block.chunks_exact(width).enumerate() {
                    for k in 0..self.kernel {
                        let Some(src) = self.source(t, k) else {
                            continue;
                        };
                        let target = &mut xb[src * c..(src + 1) * c];
                        let taps = &row[k * c..(k + 1) * c];
                        target.iter_mut().zip(taps).for_each(|(v, d)| *v += d);
                    }
                }
            });
        x
    }
}

/// `e^x` in f32 (Cephes' `expf`: `x = n ln 2 + r`, a degree-5 polynomial in `r`; relative error
/// about 1e-7), branch-free so that loops over it vectorize. Clamped to [-87, 88].
#[inline(always)]
fn exp(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer, kept in the low bits
    let x = x.clamp(-87.0, 88.0);
    let rounded = x * std::f32::consts::LOG2_E + ROUND;
    let n = rounded - ROUND;
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let poly = ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 0.166_666_65)
        * r
        + 0.5;
    let e = poly * r * r + r + 1.0;
    // 2^n from the bits of `rounded + 127` (n + 127 in the low mantissa bits, moved to the
    // exponent field): no float-to-int conversion, which would not vectorize as well.
    e * f32::from_bits((rounded + 127.0).to_bits() << 23)
}

/// Mish of one value (`x * tanh(softplus(x))`, the identity above 20 where they agree in f32):
/// `x n / (n + 2)` with `n = e^x (e^x + 2)`.
#[inline(always)]
pub(crate) fn mish(x: f32) -> f32 {
    let e = exp(x.min(20.0));
    let n = e * (e + 2.0);
    let y = x * n / (n + 2.0);
    if x > 20.0 {
        x
    } else {
        y
    }
}

/// The derivative of [`mish`] (finite everywhere, unlike the composite formula's).
#[inline(always)]
pub(crate) fn mish_grad(x: f32) -> f32 {
    let e = exp(x.min(20.0));
    let n = e * (e + 2.0);
    let w = n / (n + 2.0);
    let sigmoid = e / (1.0 + e);
    let d = w + x * (1.0 - w * w) * sigmoid;
    if x > 20.0 {
        1.0
    } else {
        d
    }
}

/// The activation fused into a [`GroupNorm`] pass: its value and its slope at a pre-activation
/// value (a type, so each pass compiles to its own vectorized loop).
pub(crate) trait Activation: Sync {
    /// The activation of `x`.
    fn value(x: f32) -> f32;
    /// Its derivative at `x`.
    fn slope(x: f32) -> f32;
}

/// Mish ([`mish`]), the U-Net's and the small image encoder's.
pub(crate) struct Mish;

impl Activation for Mish {
    #[inline(always)]
    fn value(x: f32) -> f32 {
        mish(x)
    }

    #[inline(always)]
    fn slope(x: f32) -> f32 {
        mish_grad(x)
    }
}

/// ReLU, ResNet's (slope 0 at 0, as torch's).
pub(crate) struct Relu;

impl Activation for Relu {
    #[inline(always)]
    fn value(x: f32) -> f32 {
        x.max(0.0)
    }

    #[inline(always)]
    fn slope(x: f32) -> f32 {
        if x > 0.0 {
            1.0
        } else {
            0.0
        }
    }
}

/// No activation (a norm whose output is summed with a residual first).
pub(crate) struct Identity;

impl Activation for Identity {
    #[inline(always)]
    fn value(x: f32) -> f32 {
        x
    }

    #[inline(always)]
    fn slope(_: f32) -> f32 {
        1.0
    }
}

/// Mean and 1/std of one group of a `(L, C)` sequence (statistics in f64).
#[derive(Debug, Clone, Copy)]
pub(crate) struct GroupStats {
    mean: f64,
    rstd: f64,
}

/// GroupNorm (eps 1e-5) with per-channel scale and shift over channels-last sequences.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GroupNorm<'a> {
    pub(crate) gamma: &'a [f32],
    pub(crate) beta: &'a [f32],
    pub(crate) groups: usize,
}

/// Per-channel sums and sums of squares over the rows of one sequence, in f64.
#[inline(always)]
fn channel_moments(rows: &[f32], c: usize) -> (Vec<f64>, Vec<f64>) {
    let (mut sums, mut squares) = (vec![0f64; c], vec![0f64; c]);
    for row in rows.chunks_exact(c) {
        for ((s, q), v) in sums.iter_mut().zip(squares.iter_mut()).zip(row) {
            let v = f64::from(*v);
            *s += v;
            *q += v * v;
        }
    }
    (sums, squares)
}

impl GroupNorm<'_> {
    fn per(&self) -> usize {
        self.gamma.len() / self.groups
    }

    #[inline(always)]
    fn stats(&self, y: &[f32]) -> Vec<GroupStats> {
        let c = self.gamma.len();
        let per = self.per();
        let count = (y.len() / c * per) as f64;
        let (sums, squares) = channel_moments(y, c);
        (0..self.groups)
            .map(|g| {
                let sum: f64 = sums[g * per..(g + 1) * per].iter().sum();
                let sq: f64 = squares[g * per..(g + 1) * per].iter().sum();
                let mean = sum / count;
                let var = (sq / count - mean * mean).max(0.0);
                GroupStats {
                    mean,
                    rstd: 1.0 / (var + EPS).sqrt(),
                }
            })
            .collect()
    }

    /// Per channel, `xhat = y * scale + shift`.
    fn normalizer(&self, stats: &[GroupStats]) -> (Vec<f32>, Vec<f32>) {
        let per = self.per();
        (0..self.gamma.len())
            .map(|ch| {
                let s = stats[ch / per];
                (s.rstd as f32, (-s.mean * s.rstd) as f32)
            })
            .unzip()
    }

    /// `A(GroupNorm(y))` for `batch` sequences of `y` (`(B, L, C)`), with the statistics
    /// (`B x groups`) the backward pass needs.
    pub(crate) fn forward<A: Activation>(
        &self,
        y: &[f32],
        batch: usize,
    ) -> (Vec<f32>, Vec<GroupStats>) {
        let sample = y.len() / batch.max(1);
        let mut z = vec![0.0; y.len()];
        let stats: Vec<Vec<GroupStats>> = z
            .par_chunks_mut(sample)
            .zip(y.par_chunks(sample))
            .with_min_len(samples_per_task(sample))
            .map(|(z, y)| {
                vectorized(NormForward::<A> {
                    norm: self,
                    y,
                    z,
                    activation: PhantomData,
                })
            })
            .collect();
        (z, stats.concat())
    }

    /// [`GroupNorm::forward`] of one sequence into `zb`.
    #[inline(always)]
    fn forward_sample<A: Activation>(&self, yb: &[f32], zb: &mut [f32]) -> Vec<GroupStats> {
        let c = self.gamma.len();
        let stats = self.stats(yb);
        let (scale, shift) = self.normalizer(&stats);
        // a = xhat * gamma + beta, folded into one multiply-add per value.
        let a_scale: Vec<f32> = scale.iter().zip(self.gamma).map(|(s, g)| s * g).collect();
        let a_shift: Vec<f32> = shift
            .iter()
            .zip(self.gamma)
            .zip(self.beta)
            .map(|((s, g), b)| s * g + b)
            .collect();
        for (zr, yr) in zb.chunks_exact_mut(c).zip(yb.chunks_exact(c)) {
            for (((out, v), s), t) in zr.iter_mut().zip(yr).zip(&a_scale).zip(&a_shift) {
                *out = A::value(v * s + t);
            }
        }
        stats
    }

    /// Backward of [`GroupNorm::forward`]: returns `dy` and adds to `dgamma`, `dbeta`.
    pub(crate) fn backward<A: Activation>(
        &self,
        y: &[f32],
        stats: &[GroupStats],
        dz: &[f32],
        batch: usize,
        dgamma: &mut [f32],
        dbeta: &mut [f32],
    ) -> Vec<f32> {
        let c = self.gamma.len();
        let groups = self.groups;
        let sample = y.len() / batch.max(1);
        let mut dy = vec![0.0; y.len()];
        let partials: Vec<(Vec<f32>, Vec<f32>)> = dy
            .par_chunks_mut(sample)
            .with_min_len(samples_per_task(sample))
            .enumerate()
            .map(|(b, dyb)| {
                let yb = &y[b * sample..(b + 1) * sample];
                let dzb = &dz[b * sample..(b + 1) * sample];
                let st = &stats[b * groups..(b + 1) * groups];
                vectorized(NormBackward::<A> {
                    norm: self,
                    y: yb,
                    stats: st,
                    dz: dzb,
                    dy: dyb,
                    activation: PhantomData,
                })
            })
            .collect();
        // Summed in batch order, so the result does not depend on the thread count.
        let (mut total_g, mut total_b) = (vec![0f64; c], vec![0f64; c]);
        for (dg, db) in &partials {
            total_g
                .iter_mut()
                .zip(dg)
                .for_each(|(t, v)| *t += f64::from(*v));
            total_b
                .iter_mut()
                .zip(db)
                .for_each(|(t, v)| *t += f64::from(*v));
        }
        dgamma
            .iter_mut()
            .zip(&total_g)
            .for_each(|(g, v)| *g += *v as f32);
        dbeta
            .iter_mut()
            .zip(&total_b)
            .for_each(|(g, v)| *g += *v as f32);
        dy
    }

    /// [`GroupNorm::backward`] of one sequence: writes `dy` into `dyb`, returns its
    /// per-channel `(dgamma, dbeta)`.
    #[inline(always)]
    fn backward_sample<A: Activation>(
        &self,
        yb: &[f32],
        st: &[GroupStats],
        dzb: &[f32],
        dyb: &mut [f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let c = self.gamma.len();
        let per = self.per();
        let count = (yb.len() / c * per) as f64;
        let (scale, shift) = self.normalizer(st);
        // Pass 1: da = dz * A'(a) (kept in dyb), and per channel sum(da xhat), sum(da).
        let (mut dg, mut db) = (vec![0f32; c], vec![0f32; c]);
        // Every slice cut to `c` values, so the loops below carry no bounds checks and vectorize.
        let (scale, shift) = (&scale[..c], &shift[..c]);
        let (gamma, beta) = (&self.gamma[..c], &self.beta[..c]);
        let (dg_c, db_c) = (&mut dg[..c], &mut db[..c]);
        for ((dr, yr), zr) in dyb
            .chunks_exact_mut(c)
            .zip(yb.chunks_exact(c))
            .zip(dzb.chunks_exact(c))
        {
            let (dr, yr, zr) = (&mut dr[..c], &yr[..c], &zr[..c]);
            for ch in 0..c {
                let x = yr[ch] * scale[ch] + shift[ch];
                let da = zr[ch] * A::slope(x * gamma[ch] + beta[ch]);
                dr[ch] = da;
                dg_c[ch] += da * x;
                db_c[ch] += da;
            }
        }
        // With dxhat = da gamma: dy = rstd (dxhat - mean(dxhat) - xhat mean(dxhat xhat)),
        // per channel da * k_da + xhat * k_x + k_0.
        let (mut k_da, mut k_x, mut k_0) = (vec![0f32; c], vec![0f32; c], vec![0f32; c]);
        for (g, group) in st.iter().enumerate() {
            let channels = g * per..(g + 1) * per;
            let m1: f64 = channels
                .clone()
                .map(|ch| f64::from(gamma[ch]) * f64::from(db_c[ch]))
                .sum::<f64>()
                / count;
            let m2: f64 = channels
                .clone()
                .map(|ch| f64::from(gamma[ch]) * f64::from(dg_c[ch]))
                .sum::<f64>()
                / count;
            let rstd = group.rstd;
            for ch in channels {
                k_da[ch] = (rstd * f64::from(gamma[ch])) as f32;
                k_x[ch] = (-rstd * m2) as f32;
                k_0[ch] = (-rstd * m1) as f32;
            }
        }
        let (k_da, k_x, k_0) = (&k_da[..c], &k_x[..c], &k_0[..c]);
        for (dr, yr) in dyb.chunks_exact_mut(c).zip(yb.chunks_exact(c)) {
            let (dr, yr) = (&mut dr[..c], &yr[..c]);
            for ch in 0..c {
                let x = yr[ch] * scale[ch] + shift[ch];
                dr[ch] = dr[ch] * k_da[ch] + x * k_x[ch] + k_0[ch];
            }
        }
        (dg, db)
    }
}

/// [`GroupNorm::forward`] of one sequence, as a [`Kernel`].
struct NormForward<'a, A> {
    norm: &'a GroupNorm<'a>,
    y: &'a [f32],
    z: &'a mut [f32],
    activation: PhantomData<A>,
}

impl<A: Activation> Kernel for NormForward<'_, A> {
    type Output = Vec<GroupStats>;

    #[inline(always)]
    fn run(self) -> Vec<GroupStats> {
        self.norm.forward_sample::<A>(self.y, self.z)
    }
}

/// [`GroupNorm::backward`] of one sequence, as a [`Kernel`].
struct NormBackward<'a, A> {
    norm: &'a GroupNorm<'a>,
    y: &'a [f32],
    stats: &'a [GroupStats],
    dz: &'a [f32],
    dy: &'a mut [f32],
    activation: PhantomData<A>,
}

impl<A: Activation> Kernel for NormBackward<'_, A> {
    type Output = (Vec<f32>, Vec<f32>);

    #[inline(always)]
    fn run(self) -> (Vec<f32>, Vec<f32>) {
        self.norm
            .backward_sample::<A>(self.y, self.stats, self.dz, self.dy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::tests::on_threads;

    /// The largest absolute difference between computed and exact values.
    fn worst_error(got: &[f32], expected: &[f64]) -> f64 {
        got.iter()
            .zip(expected)
            .map(|(got, want)| (f64::from(*got) - want).abs())
            .fold(0.0, f64::max)
    }

    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = dpdata_schemas::rng::Rng::new(seed);
        (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect()
    }

    #[test]
    fn matmul_handles_transposed_views_and_accumulates() {
        let a = values(6, 1); // 2x3
        let b = values(12, 2); // 3x4
        let mut c = vec![0.0; 8];
        matmul(&mut c, Mat::new(&a, 2, 3), Mat::new(&b, 3, 4), false);
        for i in 0..2 {
            for j in 0..4 {
                let expected: f32 = (0..3).map(|k| a[i * 3 + k] * b[k * 4 + j]).sum();
                assert!((c[i * 4 + j] - expected).abs() < 1e-6);
            }
        }
        // (b^T)^T a^T ... as c^T = b^T a^T, read through views of the same buffers.
        let mut ct = vec![1.0; 8];
        matmul(
            &mut ct,
            Mat::new(&b, 3, 4).t(),
            Mat::new(&a, 2, 3).t(),
            true,
        );
        for i in 0..2 {
            for j in 0..4 {
                assert!((ct[j * 2 + i] - 1.0 - c[i * 4 + j]).abs() < 1e-6);
            }
        }
    }

    /// A product large enough to be cut into parts, through each library: close to an f64 product,
    /// and bit-identical on one thread and on two.
    #[test]
    fn split_products_match_and_do_not_depend_on_the_thread_count() {
        let (m, k, n) = (520, 130, 256); // 17.3 M multiply-adds: 2 parts, the second ragged
        let a = values(m * k, 5);
        let b = values(k * n, 6);
        let parts = (m * n * k / PART_WORK).clamp(1, MAX_PARTS);
        assert_eq!(parts, 2, "the shape must split");
        let expected: Vec<f64> = (0..m * n)
            .map(|ij| {
                let (i, j) = (ij / n, ij % n);
                (0..k)
                    .map(|p| f64::from(a[i * k + p]) * f64::from(b[p * n + j]))
                    .sum()
            })
            .collect();
        let mut backends = vec![Backend::Gemm];
        if Blas::get().is_some() {
            backends.push(Backend::OpenBlas);
        } else {
            eprintln!("OpenBLAS is not installed: its product path is not tested here");
        }
        for backend in backends {
            let run = |threads: usize| {
                let mut c = vec![0.0; m * n];
                on_threads(threads, || {
                    matmul_on(
                        backend,
                        &mut c,
                        Mat::new(&a, m, k),
                        Mat::new(&b, k, n),
                        false,
                    )
                });
                c
            };
            let (one, two) = (run(1), run(2));
            assert_eq!(one, two, "{backend:?}: 1 vs 2 threads");
            let worst = worst_error(&one, &expected);
            assert!(worst < 1e-4, "{backend:?}: off by {worst}");
        }
        // A deep product (a weight's gradient: a long reduction into a small output) is cut along
        // the reduction; accumulating adds to what `c` held.
        let (dm, dk, dn) = (48, 8192, 64);
        assert!(
            dk >= DEEP * dm.max(dn) && dm * dn * dk / PART_WORK >= 2,
            "the shape must split"
        );
        let a = values(dm * dk, 9);
        let b = values(dk * dn, 10);
        let expected: Vec<f64> = (0..dm * dn)
            .map(|ij| {
                let (i, j) = (ij / dn, ij % dn);
                0.5 + (0..dk)
                    .map(|p| f64::from(a[i * dk + p]) * f64::from(b[p * dn + j]))
                    .sum::<f64>()
            })
            .collect();
        let run = |threads: usize| {
            let mut c = vec![0.5; dm * dn];
            on_threads(threads, || {
                matmul_deep(&mut c, Mat::new(&a, dm, dk), Mat::new(&b, dk, dn), true)
            });
            c
        };
        let (one, two) = (run(1), run(2));
        assert_eq!(one, two, "deep product: 1 vs 2 threads");
        let worst = worst_error(&one, &expected);
        assert!(worst < 1e-3, "deep product off by {worst}");
        // A wide product (more columns than rows) is cut along its columns.
        let (m, n) = (130, 520);
        let a = values(m * k, 7);
        let b = values(k * n, 8);
        let mut gemm_c = vec![0.0; m * n];
        matmul_on(
            Backend::Gemm,
            &mut gemm_c,
            Mat::new(&a, m, k),
            Mat::new(&b, k, n),
            false,
        );
        let mut preferred = vec![0.0; m * n];
        matmul(
            &mut preferred,
            Mat::new(&a, m, k),
            Mat::new(&b, k, n),
            false,
        );
        let worst = gemm_c
            .iter()
            .zip(&preferred)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(worst < 1e-4, "gemm vs the preferred library: {worst}");
    }

    /// `<gather(x), g> == <x, scatter(g)>` for both strides.
    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        for (kernel, pad, stride) in [(5, 2, 1), (3, 1, 2), (3, 1, 1)] {
            let w = Windows {
                batch: 3,
                len: 8,
                channels: 4,
                kernel,
                pad,
                stride,
            };
            let x = values(3 * 8 * 4, 3);
            let cols = w.gather(&x);
            let g = values(cols.len(), 4);
            let left: f64 = cols.iter().zip(&g).map(|(a, b)| f64::from(a * b)).sum();
            let back = w.scatter(&g);
            let right: f64 = x.iter().zip(&back).map(|(a, b)| f64::from(a * b)).sum();
            assert!(
                (left - right).abs() < 1e-4,
                "k{kernel} s{stride}: {left} vs {right}"
            );
            assert_eq!(w.out_len(), 8 / stride);
        }
    }

    /// The GroupNorm backward, with each activation, against central differences of the forward.
    #[test]
    fn norm_backward_matches_finite_differences() {
        norm_backward_matches_finite_differences_for::<Mish>();
        norm_backward_matches_finite_differences_for::<Relu>();
        norm_backward_matches_finite_differences_for::<Identity>();
    }

    fn norm_backward_matches_finite_differences_for<A: Activation>() {
        let (batch, len, c) = (2, 4, 8);
        let gamma: Vec<f32> = values(c, 5).iter().map(|v| 1.0 + 0.5 * v).collect();
        let beta = values(c, 6);
        let norm = GroupNorm {
            gamma: &gamma,
            beta: &beta,
            groups: 2,
        };
        let y: Vec<f32> = values(batch * len * c, 7).iter().map(|v| 3.0 * v).collect();
        let weights = values(y.len(), 8);
        let objective = |y: &[f32]| -> f64 {
            let (z, _) = norm.forward::<A>(y, batch);
            z.iter().zip(&weights).map(|(a, b)| f64::from(a * b)).sum()
        };
        let (_, stats) = norm.forward::<A>(&y, batch);
        let (mut dgamma, mut dbeta) = (vec![0.0; c], vec![0.0; c]);
        let dy = norm.backward::<A>(&y, &stats, &weights, batch, &mut dgamma, &mut dbeta);
        for i in [0, 5, 17, 40, 63] {
            let h = 1e-2f32;
            let (mut up, mut down) = (y.clone(), y.clone());
            up[i] += h;
            down[i] -= h;
            let numeric = (objective(&up) - objective(&down)) / f64::from(2.0 * h);
            assert!(
                (numeric - f64::from(dy[i])).abs() < 2e-3,
                "dy[{i}]: {numeric} vs {}",
                dy[i]
            );
        }
        assert!(dgamma.iter().any(|v| v.abs() > 1e-3) && dbeta.iter().any(|v| v.abs() > 1e-3));
    }
}
