//! Per-dimension affine normalizers `y = x * scale + offset`, fitted from statistics.

use serde::{Deserialize, Serialize};

use crate::config::NormalizeMode;
use crate::stats::VectorStats;

/// Ranges (or stds) under this are treated as constant, as diffusion_policy's `range_eps`.
pub const RANGE_EPS: f64 = 1e-4;

/// A fitted normalizer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// The mode it was fitted with.
    pub mode: NormalizeMode,
    /// Per-dim scale.
    pub scale: Vec<f64>,
    /// Per-dim offset.
    pub offset: Vec<f64>,
}

impl Normalizer {
    /// Fits `mode` to statistics.
    pub fn fit(mode: NormalizeMode, stats: &VectorStats) -> Normalizer {
        let (scale, offset) = stats
            .dims
            .iter()
            .map(|d| match mode {
                NormalizeMode::MinMax => limits(d.min, d.max),
                NormalizeMode::Quantile => limits(d.quantile(0.01), d.quantile(0.99)),
                NormalizeMode::MeanStd => {
                    let std = d.std();
                    let scale = if std < RANGE_EPS { 1.0 } else { 1.0 / std };
                    (scale, -d.mean * scale)
                }
                NormalizeMode::Identity => (1.0, 0.0),
            })
            .unzip();
        Normalizer {
            mode,
            scale,
            offset,
        }
    }

    /// Normalizes row-major rows of `scale.len()` values.
    pub fn normalize(&self, values: &[f64]) -> Vec<f64> {
        let d = self.scale.len();
        values
            .iter()
            .enumerate()
            .map(|(i, x)| x * self.scale[i % d] + self.offset[i % d])
            .collect()
    }

    /// The inverse of [`Normalizer::normalize`].
    pub fn unnormalize(&self, values: &[f64]) -> Vec<f64> {
        let d = self.scale.len();
        values
            .iter()
            .enumerate()
            .map(|(i, y)| (y - self.offset[i % d]) / self.scale[i % d])
            .collect()
    }
}

/// diffusion_policy `limits` to [-1, 1]: `scale = 2 / (max - min)`, `offset = -1 - scale * min`;
/// a range under [`RANGE_EPS`] gets scale 1 and maps its values to `x - min` (0 for a constant).
fn limits(min: f64, max: f64) -> (f64, f64) {
    let range = max - min;
    if range.is_nan() || range < RANGE_EPS {
        return (1.0, -min);
    }
    let scale = 2.0 / range;
    (scale, -1.0 - scale * min)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(rows: &[f32], dim: usize) -> VectorStats {
        let mut s = VectorStats::new(dim);
        s.push_rows(rows);
        s
    }

    #[test]
    fn min_max_matches_diffusion_policy_limits_for_pusht_actions() {
        let n = Normalizer::fit(
            NormalizeMode::MinMax,
            &stats(&[12.0, 25.0, 511.0, 511.0, 100.0, 300.0], 2),
        );
        assert!((n.scale[0] - 0.004_008_016).abs() < 1e-8);
        assert!((n.offset[1] + 1.102_880_658).abs() < 1e-8);
        let y = n.normalize(&[12.0, 511.0]);
        assert!(
            (y[0] + 1.0).abs() < 1e-12 && (y[1] - 1.0).abs() < 1e-12,
            "{y:?}"
        );
    }

    #[test]
    fn constant_dims_map_to_zero_and_every_mode_inverts() {
        let s = stats(&[3.0, 1.0, 3.0, 2.0, 3.0, 5.0, 3.00001, 4.0], 2);
        let n = Normalizer::fit(NormalizeMode::MinMax, &s);
        assert_eq!(n.normalize(&[3.0, 1.0])[0], 0.0);
        for mode in [
            NormalizeMode::MinMax,
            NormalizeMode::MeanStd,
            NormalizeMode::Quantile,
            NormalizeMode::Identity,
        ] {
            let n = Normalizer::fit(mode, &s);
            let x = [2.5, 4.5, 3.0, 1.0];
            let back = n.unnormalize(&n.normalize(&x));
            for (a, b) in back.iter().zip(x) {
                assert!((a - b).abs() < 1e-12, "{mode:?}");
            }
        }
    }

    #[test]
    fn mean_std_standardizes() {
        let n = Normalizer::fit(NormalizeMode::MeanStd, &stats(&[1.0, 2.0, 3.0, 4.0], 1));
        let y = n.normalize(&[2.5, 2.5 + 1.118_033_988_749_895]);
        assert!(y[0].abs() < 1e-12 && (y[1] - 1.0).abs() < 1e-12);
    }
}
