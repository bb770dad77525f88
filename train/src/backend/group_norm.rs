//! GroupNorm (eps 1e-5) fused with its activation over channels-last sequences, forward and
//! backward, statistics in f64 and every reduction in a fixed order.

use std::marker::PhantomData;

use rayon::prelude::*;

use super::activation::Activation;
use super::samples_per_task;
use super::simd::{vectorized, Kernel};

/// GroupNorm's epsilon (torch's default).
const EPS: f64 = 1e-5;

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
    use crate::backend::activation::{Identity, Mish, Relu};
    use crate::backend::values;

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
