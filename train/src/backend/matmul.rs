//! Strided matrix products: through OpenBLAS when the machine has it ([`super::blas`]), else
//! gemm's runtime-dispatched SIMD kernels; a large product cut by shape alone into parts that
//! rayon's threads share, so results do not depend on the thread count.

use rayon::prelude::*;

use super::bias::add_into;
use super::blas::{Blas, Operand};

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::values;
    use crate::nn::unet::tests::on_threads;

    /// The largest absolute difference between computed and exact values.
    fn worst_error(got: &[f32], expected: &[f64]) -> f64 {
        got.iter()
            .zip(expected)
            .map(|(got, want)| (f64::from(*got) - want).abs())
            .fold(0.0, f64::max)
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
}
