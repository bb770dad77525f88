//! im2col for 2-D convolutions over channels-last frames `(B, H, W, C)`, and its adjoint: one row
//! per output position, column `(kh * K + kw) * C + c` holding tap `(kh, kw)` of channel `c`, the
//! order a packed `(C_out, K, K, C_in)` weight multiplies.

use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::samples_per_task;

/// The windows of a zero-padded 2-D convolution (or pool) over a batch of frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Windows2d {
    pub(crate) batch: usize,
    pub(crate) height: usize,
    pub(crate) width: usize,
    pub(crate) channels: usize,
    pub(crate) kernel: usize,
    pub(crate) stride: usize,
    pub(crate) pad: usize,
}

impl Windows2d {
    fn out(&self, n: usize) -> usize {
        (n + 2 * self.pad - self.kernel) / self.stride + 1
    }

    /// Output rows.
    pub(crate) fn out_height(&self) -> usize {
        self.out(self.height)
    }

    /// Output columns.
    pub(crate) fn out_width(&self) -> usize {
        self.out(self.width)
    }

    /// Output positions per frame.
    pub(crate) fn out_positions(&self) -> usize {
        self.out_height() * self.out_width()
    }

    /// Values per input frame.
    pub(crate) fn frame_len(&self) -> usize {
        self.height * self.width * self.channels
    }

    fn row_width(&self) -> usize {
        self.kernel * self.kernel * self.channels
    }

    /// The input row (or column) tap `k` of output `o` reads, if inside the frame.
    fn source(&self, o: usize, k: usize, n: usize) -> Option<usize> {
        (o * self.stride + k)
            .checked_sub(self.pad)
            .filter(|s| *s < n)
    }

    /// The input position of tap `(kh, kw)` of output `(oh, ow)`, if inside the frame.
    pub(crate) fn tap(&self, (oh, ow): (usize, usize), (kh, kw): (usize, usize)) -> Option<usize> {
        let row = self.source(oh, kh, self.height)?;
        let col = self.source(ow, kw, self.width)?;
        Some(row * self.width + col)
    }

    /// A convolution whose windows are its input (1x1, stride 1, no padding).
    pub(crate) fn is_identity(&self) -> bool {
        self.kernel == 1 && self.stride == 1 && self.pad == 0
    }

    /// im2col: `(B * H_out * W_out, K * K * C)`, zeros where a window leaves the frame.
    #[allow(unsafe_code)]
    pub(crate) fn gather(&self, x: &[f32]) -> Vec<f32> {
        let (c, frame) = (self.channels, self.frame_len());
        assert_eq!(x.len(), self.batch * frame, "im2col input size");
        let (out_w, row_width) = (self.out_width(), self.row_width());
        let block_len = self.out_positions() * row_width;
        let total = self.batch * block_len;
        let mut cols = Vec::with_capacity(total);
        cols.spare_capacity_mut()[..total]
            .par_chunks_mut(block_len.max(1))
            .with_min_len(samples_per_task(block_len))
            .enumerate()
            .for_each(|(b, block)| {
                let xb = &x[b * frame..(b + 1) * frame];
                for (o, row) in block.chunks_exact_mut(row_width).enumerate() {
                    let out = (o / out_w, o % out_w);
                    for (t, tap) in row.chunks_exact_mut(c).enumerate() {
                        match self.tap(out, (t / self.kernel, t % self.kernel)) {
                            Some(src) => {
                                for (slot, v) in tap.iter_mut().zip(&xb[src * c..(src + 1) * c]) {
                                    slot.write(*v);
                                }
                            }
                            None => tap.fill(MaybeUninit::new(0.0)),
                        }
                    }
                }
            });
        // SAFETY: every tap of every row was written above.
        unsafe { cols.set_len(total) };
        cols
    }

    /// col2im, the adjoint of [`Windows2d::gather`]: each column summed back onto the input
    /// position it came from, giving `(B, H, W, C)`.
    pub(crate) fn scatter(&self, cols: &[f32]) -> Vec<f32> {
        let (c, frame) = (self.channels, self.frame_len());
        let (out_w, row_width) = (self.out_width(), self.row_width());
        let block_len = self.out_positions() * row_width;
        assert_eq!(cols.len(), self.batch * block_len, "col2im input size");
        let mut x = vec![0.0; self.batch * frame];
        x.par_chunks_mut(frame.max(1))
            .with_min_len(samples_per_task(frame))
            .enumerate()
            .for_each(|(b, xb)| {
                let block = &cols[b * block_len..(b + 1) * block_len];
                for (o, row) in block.chunks_exact(row_width).enumerate() {
                    let out = (o / out_w, o % out_w);
                    for (t, tap) in row.chunks_exact(c).enumerate() {
                        if let Some(src) = self.tap(out, (t / self.kernel, t % self.kernel)) {
                            let target = &mut xb[src * c..(src + 1) * c];
                            target.iter_mut().zip(tap).for_each(|(v, d)| *v += d);
                        }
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

    /// `<gather(x), g> == <x, scatter(g)>`, and a tap reads the pixel it names.
    #[test]
    fn col2im_is_the_adjoint_of_im2col() {
        for (kernel, stride, pad) in [(3, 1, 1), (3, 2, 1), (7, 2, 3), (1, 2, 0)] {
            let w = Windows2d {
                batch: 2,
                height: 9,
                width: 7,
                channels: 3,
                kernel,
                stride,
                pad,
            };
            let x = values(w.batch * w.frame_len(), 1);
            let cols = w.gather(&x);
            let g = values(cols.len(), 2);
            let left: f64 = cols.iter().zip(&g).map(|(a, b)| f64::from(a * b)).sum();
            let back = w.scatter(&g);
            let right: f64 = x.iter().zip(&back).map(|(a, b)| f64::from(a * b)).sum();
            assert!(
                (left - right).abs() < 1e-4,
                "k{kernel} s{stride}: {left} vs {right}"
            );
        }
        let w = Windows2d {
            batch: 1,
            height: 4,
            width: 5,
            channels: 2,
            kernel: 3,
            stride: 2,
            pad: 1,
        };
        assert_eq!((w.out_height(), w.out_width()), (2, 3));
        let x: Vec<f32> = (0..w.frame_len()).map(|v| v as f32).collect();
        let cols = w.gather(&x);
        // Output (1, 2) is centred on input (2, 4); its tap (0, 0) reads (1, 3), channel 1.
        let row = (3 + 2) * 18;
        assert_eq!(cols[row + 1], ((5 + 3) * 2 + 1) as f32);
        // Its tap (2, 2) would read column 5: outside, so zero.
        assert_eq!(cols[row + 8 * 2], 0.0);
    }
}
