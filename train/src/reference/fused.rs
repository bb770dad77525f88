//! Fused CPU operations with hand-written backward passes, for the hot path of the channels-last
//! U-Net: im2col (its backward is col2im) and GroupNorm. Each replaces a dozen small candle ops
//! (pads, narrows, stacks, reductions over strided views); tests check both against the composed
//! candle ops they replace.

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::cpu::contiguous;

/// How columns are laid out in an im2col row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnOrder {
    /// `c * K + j`: torch's Conv1d weight `(C_out, C_in, K)` flattened.
    ChannelMajor,
    /// `j * C + c`: taps side by side (the polyphase transposed convolution).
    TapMajor,
}

/// The im2col of a channels-last `(B, L, C)` input for a kernel of `kernel` taps, `pad` zeros on
/// each side and `stride`: rows `(b, m)` for `m < L / stride`, tap `j` reading `x[b, m * stride + j - pad]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Im2Col {
    /// Taps.
    pub kernel: usize,
    /// Zeros on each side.
    pub pad: usize,
    /// Step between output positions.
    pub stride: usize,
    /// Column layout.
    pub order: ColumnOrder,
}

impl Im2Col {
    fn column(&self, c: usize, j: usize, channels: usize) -> usize {
        match self.order {
            ColumnOrder::ChannelMajor => c * self.kernel + j,
            ColumnOrder::TapMajor => j * channels + c,
        }
    }

    /// The input position tap `j` of output `m` reads, if inside the sequence.
    fn source(&self, m: usize, j: usize, length: usize) -> Option<usize> {
        (m * self.stride + j)
            .checked_sub(self.pad)
            .filter(|p| *p < length)
    }

    /// Applies it to `(B, L, C)`, giving `(B * L / stride, C * kernel)`; differentiable.
    pub fn apply(self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.contiguous()?.apply_op1(Im2ColOp(Geometry {
            im2col: self,
            dims: x.dims3()?,
        }))
    }
}

/// An [`Im2Col`] bound to an input shape `(B, L, C)`.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    im2col: Im2Col,
    dims: (usize, usize, usize),
}

/// `(B, L, C, output length, columns per row)`.
type Sizes = (usize, usize, usize, usize, usize);

impl Geometry {
    /// The op's [`Sizes`].
    fn sizes(&self) -> Sizes {
        let (b, l, c) = self.dims;
        (b, l, c, l / self.im2col.stride, c * self.im2col.kernel)
    }

    /// An op's input as one contiguous slice, with the sizes and the im2col it works with.
    fn input<'a>(
        &self,
        storage: &'a CpuStorage,
        layout: &Layout,
        op: &str,
    ) -> candle_core::Result<(&'a [f32], Sizes, Im2Col)> {
        Ok((contiguous(storage, layout, op)?, self.sizes(), self.im2col))
    }
}

struct Im2ColOp(Geometry);

impl CustomOp1 for Im2ColOp {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (x, (b, l, c, out_len, width), op) = self.0.input(storage, layout, "im2col")?;
        let mut cols = vec![0f32; b * out_len * width];
        cols.par_chunks_mut(width)
            .enumerate()
            .for_each(|(row, out)| {
                let (batch, m) = (row / out_len, row % out_len);
                for j in 0..op.kernel {
                    if let Some(p) = op.source(m, j, l) {
                        let src = &x[(batch * l + p) * c..(batch * l + p + 1) * c];
                        match op.order {
                            ColumnOrder::TapMajor => out[j * c..(j + 1) * c].copy_from_slice(src),
                            ColumnOrder::ChannelMajor => {
                                for (ch, v) in src.iter().enumerate() {
                                    out[ch * op.kernel + j] = *v;
                                }
                            }
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(cols), Shape::from((b * out_len, width))))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let grad = grad.contiguous()?.apply_op1_no_bwd(&Col2Im(self.0))?;
        Ok(Some(grad))
    }
}

/// The adjoint of [`Im2Col`]: sums column gradients back onto the input positions they read.
struct Col2Im(Geometry);

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (cols, (b, l, c, out_len, width), op) = self.0.input(storage, layout, "col2im")?;
        let mut x = vec![0f32; b * l * c];
        // One batch element per task: every write stays inside its own (L, C) block.
        x.par_chunks_mut(l * c).enumerate().for_each(|(batch, xb)| {
            for m in 0..out_len {
                let row = &cols[(batch * out_len + m) * width..(batch * out_len + m + 1) * width];
                for j in 0..op.kernel {
                    if let Some(p) = op.source(m, j, l) {
                        let dst = &mut xb[p * c..(p + 1) * c];
                        for (ch, d) in dst.iter_mut().enumerate() {
                            *d += row[op.column(ch, j, c)];
                        }
                    }
                }
            }
        });
        Ok((CpuStorage::F32(x), Shape::from((b, l, c))))
    }
}

/// GroupNorm over `(L, C / G)` of a channels-last `(B, L, C)` input with per-channel scale and
/// shift, eps 1e-5 (torch's default); differentiable in all three inputs.
pub fn group_norm(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    groups: usize,
) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3(
        weight,
        bias,
        GroupNormOp {
            groups,
            dims: x.dims3()?,
            direction: Direction::Forward,
        },
    )
}

const EPS: f64 = 1e-5;

/// GroupNorm over `(B, L, C)` in `groups` groups: the forward pass, with its gradient, or the
/// backward pass that gradient runs.
#[derive(Clone, Copy)]
struct GroupNormOp {
    groups: usize,
    dims: (usize, usize, usize),
    direction: Direction,
}

/// Which pass a [`GroupNormOp`] computes.
#[derive(Clone, Copy)]
enum Direction {
    /// `y` from `(x, gamma, beta)`.
    Forward,
    /// `[dx, dgamma, dbeta]` from `(x, gamma, dy)`.
    Backward,
}

/// Mean and 1/std of each (batch, group).
fn group_stats(x: &[f32], (b, l, c): (usize, usize, usize), groups: usize) -> Vec<(f64, f64)> {
    let per = c / groups;
    (0..b * groups)
        .into_par_iter()
        .map(|bg| {
            let (batch, g) = (bg / groups, bg % groups);
            let (mut sum, mut sq) = (0.0f64, 0.0f64);
            for pos in 0..l {
                let start = (batch * l + pos) * c + g * per;
                for v in &x[start..start + per] {
                    let v = f64::from(*v);
                    sum += v;
                    sq += v * v;
                }
            }
            let n = (l * per) as f64;
            let mean = sum / n;
            let var = (sq / n - mean * mean).max(0.0);
            (mean, 1.0 / (var + EPS).sqrt())
        })
        .collect()
}

impl GroupNormOp {
    /// `y = (x - mean) / std * gamma + beta` per (batch, group).
    fn forward(&self, x: &[f32], gamma: &[f32], beta: &[f32]) -> Vec<f32> {
        let (_, l, c) = self.dims;
        let per = c / self.groups;
        let stats = group_stats(x, self.dims, self.groups);
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(l * c).enumerate().for_each(|(batch, yb)| {
            for (pos, row) in yb.chunks_exact_mut(c).enumerate() {
                let xr = &x[(batch * l + pos) * c..(batch * l + pos + 1) * c];
                for (ch, out) in row.iter_mut().enumerate() {
                    let (mean, rstd) = stats[batch * self.groups + ch / per];
                    let xhat = (f64::from(xr[ch]) - mean) * rstd;
                    *out = (xhat * f64::from(gamma[ch]) + f64::from(beta[ch])) as f32;
                }
            }
        });
        y
    }

    /// `[dx, dgamma, dbeta]` packed in one vector, from `x`, `gamma` and the output gradient `dy`.
    fn backward(&self, x: &[f32], gamma: &[f32], dy: &[f32]) -> Vec<f32> {
        let (b, l, c) = self.dims;
        let groups = self.groups;
        let per = c / groups;
        let stats = group_stats(x, self.dims, groups);
        let n = b * l * c;
        let count = (l * per) as f64;
        // Per batch element: dx for its block, and its partial dgamma/dbeta (summed afterwards in
        // batch order, so the result does not depend on the thread count).
        let parts: Vec<(Vec<f32>, Vec<f64>, Vec<f64>)> = (0..b)
            .into_par_iter()
            .map(|batch| {
                let mut dgamma = vec![0f64; c];
                let mut dbeta = vec![0f64; c];
                let mut sums = vec![(0f64, 0f64); groups];
                for pos in 0..l {
                    let base = (batch * l + pos) * c;
                    for ch in 0..c {
                        let g = ch / per;
                        let (mean, rstd) = stats[batch * groups + g];
                        let xhat = (f64::from(x[base + ch]) - mean) * rstd;
                        let d = f64::from(dy[base + ch]);
                        dgamma[ch] += d * xhat;
                        dbeta[ch] += d;
                        let dxhat = d * f64::from(gamma[ch]);
                        sums[g].0 += dxhat;
                        sums[g].1 += dxhat * xhat;
                    }
                }
                let mut dx = vec![0f32; l * c];
                for pos in 0..l {
                    let base = (batch * l + pos) * c;
                    for ch in 0..c {
                        let g = ch / per;
                        let (mean, rstd) = stats[batch * groups + g];
                        let xhat = (f64::from(x[base + ch]) - mean) * rstd;
                        let dxhat = f64::from(dy[base + ch]) * f64::from(gamma[ch]);
                        let (s, sx) = (sums[g].0 / count, sums[g].1 / count);
                        dx[pos * c + ch] = (rstd * (dxhat - s - xhat * sx)) as f32;
                    }
                }
                (dx, dgamma, dbeta)
            })
            .collect();
        let mut out = Vec::with_capacity(n + 2 * c);
        let (mut dgamma, mut dbeta) = (vec![0f64; c], vec![0f64; c]);
        for (dx, g, bt) in &parts {
            out.extend_from_slice(dx);
            for ch in 0..c {
                dgamma[ch] += g[ch];
                dbeta[ch] += bt[ch];
            }
        }
        out.extend(dgamma.iter().map(|v| *v as f32));
        out.extend(dbeta.iter().map(|v| *v as f32));
        out
    }
}

impl CustomOp3 for GroupNormOp {
    fn name(&self) -> &'static str {
        match self.direction {
            Direction::Forward => "group-norm",
            Direction::Backward => "group-norm-backward",
        }
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (x, gamma, third) = (
            contiguous(s1, l1, op)?,
            contiguous(s2, l2, op)?,
            contiguous(s3, l3, op)?,
        );
        Ok(match self.direction {
            Direction::Forward => (
                CpuStorage::F32(self.forward(x, gamma, third)),
                l1.shape().clone(),
            ),
            Direction::Backward => {
                let packed = self.backward(x, gamma, third);
                let len = packed.len();
                (CpuStorage::F32(packed), Shape::from(len))
            }
        })
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (b, l, c) = self.dims;
        let packed = x.apply_op3_no_bwd(
            &weight.contiguous()?,
            &grad.contiguous()?,
            &GroupNormOp {
                direction: Direction::Backward,
                ..*self
            },
        )?;
        let n = b * l * c;
        let dx = packed.narrow(0, 0, n)?.reshape((b, l, c))?;
        let dgamma = packed.narrow(0, n, c)?;
        let dbeta = packed.narrow(0, n + c, c)?;
        Ok((Some(dx), Some(dgamma), Some(dbeta)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use dpdata_core::rng::Rng;

    fn random(shape: &[usize], seed: u64) -> Var {
        let mut rng = Rng::new(seed);
        let n: usize = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
        Var::from_vec(values, shape, &Device::Cpu).expect("var")
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .expect("diff")
            .abs()
            .expect("abs")
            .flatten_all()
            .expect("flat")
            .max(0)
            .expect("max")
            .to_scalar::<f32>()
            .expect("scalar")
    }

    /// The composed candle ops the fused im2col replaces.
    fn reference_im2col(x: &Tensor, op: Im2Col) -> Tensor {
        let (b, l, c) = x.dims3().expect("dims");
        let out_len = l / op.stride;
        let padded = x.pad_with_zeros(1, op.pad, op.pad).expect("pad");
        let taps: Vec<Tensor> = (0..op.kernel)
            .map(|j| {
                let tap = padded.narrow(1, j, out_len * op.stride).expect("narrow");
                tap.reshape((b, out_len, op.stride, c))
                    .expect("reshape")
                    .narrow(2, 0, 1)
                    .expect("narrow")
                    .squeeze(2)
                    .expect("squeeze")
            })
            .collect();
        let stacked = match op.order {
            ColumnOrder::ChannelMajor => Tensor::stack(&taps, 3).expect("stack"),
            ColumnOrder::TapMajor => Tensor::cat(&taps, 2).expect("cat"),
        };
        stacked
            .reshape((b * out_len, c * op.kernel))
            .expect("reshape")
    }

    #[test]
    fn im2col_and_its_gradient_match_the_composed_ops() {
        let cases = [
            Im2Col {
                kernel: 5,
                pad: 2,
                stride: 1,
                order: ColumnOrder::ChannelMajor,
            },
            Im2Col {
                kernel: 3,
                pad: 1,
                stride: 2,
                order: ColumnOrder::ChannelMajor,
            },
            Im2Col {
                kernel: 3,
                pad: 1,
                stride: 1,
                order: ColumnOrder::TapMajor,
            },
        ];
        for (i, op) in cases.into_iter().enumerate() {
            let x = random(&[3, 8, 4], i as u64);
            let fused = op.apply(x.as_tensor()).expect("fused");
            let reference = reference_im2col(x.as_tensor(), op);
            assert_eq!(max_diff(&fused, &reference), 0.0, "{op:?}");
            let weight = random(fused.dims(), 10 + i as u64);
            let g_fused = (fused * weight.as_tensor())
                .expect("mul")
                .sum_all()
                .expect("sum")
                .backward()
                .expect("bwd");
            let g_ref = (reference * weight.as_tensor())
                .expect("mul")
                .sum_all()
                .expect("sum")
                .backward()
                .expect("bwd");
            let a = g_fused.get(x.as_tensor()).expect("grad");
            let b = g_ref.get(x.as_tensor()).expect("grad");
            assert!(max_diff(a, b) < 1e-5, "{op:?}");
        }
    }

    #[test]
    fn group_norm_and_its_gradients_match_the_composed_ops() {
        let x = random(&[3, 8, 16], 1);
        let gamma = random(&[16], 2);
        let beta = random(&[16], 3);
        let fused = group_norm(x.as_tensor(), gamma.as_tensor(), beta.as_tensor(), 4).expect("gn");
        let grouped = x.as_tensor().reshape((3, 8, 4, 4)).expect("r");
        let mean = grouped.mean_keepdim((1, 3)).expect("mean");
        let centered = grouped.broadcast_sub(&mean).expect("sub");
        let var = centered
            .sqr()
            .expect("sqr")
            .mean_keepdim((1, 3))
            .expect("var");
        let reference = centered
            .broadcast_div(&(var + 1e-5).expect("eps").sqrt().expect("sqrt"))
            .expect("div")
            .reshape((3, 8, 16))
            .expect("r")
            .broadcast_mul(gamma.as_tensor())
            .expect("mul")
            .broadcast_add(beta.as_tensor())
            .expect("add");
        assert!(max_diff(&fused, &reference) < 1e-5);
        let upstream = random(&[3, 8, 16], 4);
        let loss = |t: &Tensor| {
            (t * upstream.as_tensor())
                .expect("m")
                .sum_all()
                .expect("s")
                .backward()
                .expect("b")
        };
        let (gf, gr) = (loss(&fused), loss(&reference));
        for var in [&x, &gamma, &beta] {
            let d = max_diff(
                gf.get(var.as_tensor()).expect("f"),
                gr.get(var.as_tensor()).expect("r"),
            );
            assert!(d < 1e-4, "gradient differs by {d}");
        }
    }
}
