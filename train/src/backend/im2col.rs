//! im2col and its adjoint col2im for channels-last `(B, L, C)` sequences: the windows of a
//! "same"-padded 1-D convolution, one row per output position.

use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::samples_per_task;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::values;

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
}
