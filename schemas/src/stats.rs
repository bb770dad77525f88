//! Mergeable per-dimension statistics: count, mean, M2, min, max, and a quantile sketch.
//!
//! Shards computed apart merge into exactly the statistics of the whole (Chan et al.'s parallel
//! variance; the sketch's buckets add). Quantiles come from a relative-error sketch (DDSketch-style
//! logarithmic buckets, 0.5% relative accuracy), which merges without knowing the range in advance.

use serde::{Deserialize, Serialize};

/// Relative accuracy of quantile estimates.
#[cfg(test)]
const SKETCH_ALPHA: f64 = 0.005;
/// Bucket growth factor `(1 + alpha) / (1 - alpha)`.
const GAMMA: f64 = 1.010_050_251_256_281_2;
/// `1 / log2(GAMMA)`: bucket index = ceil(log2(x) / log2(GAMMA)).
const INV_LOG2_GAMMA: f64 = 69.314_140_429_494_43;
/// Mantissa bits that index the log2 table.
const TABLE_BITS: u32 = 12;

/// `log2(1 + (m + 0.5) / 2^TABLE_BITS)` for every leading-mantissa value `m`: a bucket index is then an
/// exponent, a table look-up and a multiply instead of a logarithm (relative error 2^-13 in `x`).
fn log2_table() -> &'static [f64] {
    static TABLE: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        (0..1u32 << TABLE_BITS)
            .map(|m| (1.0 + (f64::from(m) + 0.5) / f64::from(1u32 << TABLE_BITS)).log2())
            .collect()
    })
}
/// Magnitudes below this count as zero in the sketch.
const SKETCH_MIN_MAGNITUDE: f64 = 1e-9;

/// Mergeable statistics of one dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DimStats {
    /// Number of values.
    pub count: u64,
    /// Running mean.
    pub mean: f64,
    /// Sum of squared deviations from the mean.
    pub m2: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// The quantile sketch.
    pub sketch: Sketch,
}

impl Default for DimStats {
    fn default() -> Self {
        DimStats {
            count: 0,
            mean: 0.0,
            m2: 0.0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            sketch: Sketch::default(),
        }
    }
}

impl DimStats {
    /// Adds one value (Welford's update).
    pub fn push(&mut self, x: f64) {
        self.count += 1;
        let delta = x - self.mean;
        self.mean += delta / self.count as f64;
        self.m2 += delta * (x - self.mean);
        self.min = self.min.min(x);
        self.max = self.max.max(x);
        self.sketch.push(x);
    }

    /// Adds `n` copies of one value at once (exact histograms, such as image pixels).
    pub fn push_repeated(&mut self, x: f64, n: u64) {
        if n == 0 {
            return;
        }
        let mut other = DimStats {
            count: n,
            mean: x,
            m2: 0.0,
            min: x,
            max: x,
            sketch: Sketch::default(),
        };
        other.sketch.push_n(x, n);
        self.merge(&other);
    }

    /// Merges another shard's statistics into these.
    pub fn merge(&mut self, other: &DimStats) {
        if other.count == 0 {
            return;
        }
        if self.count == 0 {
            *self = other.clone();
            return;
        }
        let n = (self.count + other.count) as f64;
        let delta = other.mean - self.mean;
        self.mean += delta * other.count as f64 / n;
        self.m2 += other.m2 + delta * delta * self.count as f64 * other.count as f64 / n;
        self.count += other.count;
        self.min = self.min.min(other.min);
        self.max = self.max.max(other.max);
        self.sketch.merge(&other.sketch);
    }

    /// Population standard deviation (as LeRobot reports it).
    pub fn std(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.m2 / self.count as f64).max(0.0).sqrt()
        }
    }

    /// The `q` quantile (0..=1), clamped to [min, max]; the mean with fewer than 2 values.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.count < 2 {
            return self.mean;
        }
        self.sketch.quantile(q).clamp(self.min, self.max)
    }
}

/// Logarithmic buckets of positive and negative magnitudes plus a zero count.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Sketch {
    /// Counts of positive values by bucket index.
    pub positive: Buckets,
    /// Counts of negative values by bucket index (of the magnitude).
    pub negative: Buckets,
    /// Values of magnitude under 1e-9.
    pub zero: u64,
}

/// Dense bucket counts from a first index on (serialized as `[index, count]` pairs of the non-empty ones).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(from = "Vec<(i32, u64)>", into = "Vec<(i32, u64)>")]
pub struct Buckets {
    first: i32,
    counts: Vec<u64>,
}

impl Buckets {
    fn add(&mut self, index: i32, n: u64) {
        if self.counts.is_empty() {
            self.first = index;
        } else if index < self.first {
            let grow = (self.first - index) as usize;
            self.counts.splice(0..0, std::iter::repeat_n(0, grow));
            self.first = index;
        }
        let at = (index - self.first) as usize;
        if at >= self.counts.len() {
            self.counts.resize(at + 1, 0);
        }
        self.counts[at] += n;
    }

    /// Non-empty buckets, from the lowest index up.
    pub fn iter(&self) -> impl DoubleEndedIterator<Item = (i32, u64)> + '_ {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, c)| (self.first + i as i32, *c))
    }

    fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
}

impl From<Vec<(i32, u64)>> for Buckets {
    fn from(pairs: Vec<(i32, u64)>) -> Self {
        let mut buckets = Buckets::default();
        pairs.into_iter().for_each(|(i, n)| buckets.add(i, n));
        buckets
    }
}

impl From<Buckets> for Vec<(i32, u64)> {
    fn from(buckets: Buckets) -> Self {
        buckets.iter().collect()
    }
}

impl Sketch {
    fn bucket(magnitude: f64) -> i32 {
        let bits = magnitude.to_bits();
        let exponent = ((bits >> 52) & 0x7ff) as i32 - 1023;
        let log2 = if exponent == -1023 {
            magnitude.log2()
        } else {
            f64::from(exponent)
                + log2_table()[(bits >> (52 - TABLE_BITS)) as usize & ((1 << TABLE_BITS) - 1)]
        };
        (log2 * INV_LOG2_GAMMA).ceil() as i32
    }

    fn representative(index: i32) -> f64 {
        2.0 * GAMMA.powi(index) / (GAMMA + 1.0)
    }

    /// Adds one value.
    pub fn push(&mut self, x: f64) {
        self.push_n(x, 1);
    }

    /// Adds `n` copies of one value.
    pub fn push_n(&mut self, x: f64, n: u64) {
        if !x.is_finite() {
            return;
        }
        if x.abs() < SKETCH_MIN_MAGNITUDE {
            self.zero += n;
        } else if x > 0.0 {
            self.positive.add(Self::bucket(x), n);
        } else {
            self.negative.add(Self::bucket(-x), n);
        }
    }

    /// Adds another sketch's buckets.
    pub fn merge(&mut self, other: &Sketch) {
        other
            .positive
            .iter()
            .for_each(|(k, v)| self.positive.add(k, v));
        other
            .negative
            .iter()
            .for_each(|(k, v)| self.negative.add(k, v));
        self.zero += other.zero;
    }

    fn total(&self) -> u64 {
        self.positive.total() + self.negative.total() + self.zero
    }

    /// The value at rank `q * (n - 1)`, from the smallest value up.
    pub fn quantile(&self, q: f64) -> f64 {
        let n = self.total();
        if n == 0 {
            return 0.0;
        }
        let rank = (q.clamp(0.0, 1.0) * (n - 1) as f64).round() as u64;
        let mut seen = 0u64;
        for (index, count) in self.negative.iter().rev() {
            seen += count;
            if seen > rank {
                return -Self::representative(index);
            }
        }
        seen += self.zero;
        if seen > rank {
            return 0.0;
        }
        for (index, count) in self.positive.iter() {
            seen += count;
            if seen > rank {
                return Self::representative(index);
            }
        }
        self.positive
            .iter()
            .next_back()
            .map_or(0.0, |(i, _)| Self::representative(i))
    }
}

/// Statistics of every dimension of a vector feature.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct VectorStats {
    /// One entry per dimension.
    pub dims: Vec<DimStats>,
}

/// The quantiles LeRobot reports, by key.
pub const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

impl VectorStats {
    /// Empty statistics of `dim` dimensions.
    pub fn new(dim: usize) -> Self {
        VectorStats {
            dims: vec![DimStats::default(); dim],
        }
    }

    /// Adds row-major rows of `self.dims.len()` values each.
    pub fn push_rows(&mut self, values: &[f32]) {
        let dim = self.dims.len();
        if dim == 0 {
            return;
        }
        for row in values.chunks_exact(dim) {
            for (stats, x) in self.dims.iter_mut().zip(row) {
                stats.push(f64::from(*x));
            }
        }
    }

    /// Merges another shard, dimension by dimension.
    pub fn merge(&mut self, other: &VectorStats) {
        if self.dims.is_empty() {
            self.dims = other.dims.clone();
            return;
        }
        for (a, b) in self.dims.iter_mut().zip(&other.dims) {
            a.merge(b);
        }
    }

    /// Number of values per dimension (0 when empty).
    pub fn count(&self) -> u64 {
        self.dims.first().map_or(0, |d| d.count)
    }

    /// The summary LeRobot writes: min, max, mean, std, count and q01..q99 per dimension.
    pub fn summary(&self) -> StatsSummary {
        let per = |f: &dyn Fn(&DimStats) -> f64| self.dims.iter().map(f).collect::<Vec<f64>>();
        StatsSummary {
            min: per(&|d| d.min),
            max: per(&|d| d.max),
            mean: per(&|d| d.mean),
            std: per(&|d| d.std()),
            count: self.count(),
            quantiles: QUANTILES
                .iter()
                .map(|(name, q)| ((*name).to_string(), per(&|d| d.quantile(*q))))
                .collect(),
        }
    }
}

/// Per-dimension summary statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct StatsSummary {
    /// Minimum per dim.
    pub min: Vec<f64>,
    /// Maximum per dim.
    pub max: Vec<f64>,
    /// Mean per dim.
    pub mean: Vec<f64>,
    /// Population std per dim.
    pub std: Vec<f64>,
    /// Number of values per dim.
    pub count: u64,
    /// `q01`, `q10`, `q50`, `q90`, `q99` per dim, in that order.
    pub quantiles: Vec<(String, Vec<f64>)>,
}

impl StatsSummary {
    /// The named statistic, as LeRobot's keys name them (`min`, ..., `q99`); `count` is not a vector.
    pub fn get(&self, key: &str) -> Option<&[f64]> {
        match key {
            "min" => Some(&self.min),
            "max" => Some(&self.max),
            "mean" => Some(&self.mean),
            "std" => Some(&self.std),
            _ => self
                .quantiles
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, v)| v.as_slice()),
        }
    }
}

/// The vector statistics keys in LeRobot's order (`count` is written separately).
pub const SUMMARY_KEYS: [&str; 9] = [
    "min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99",
];

#[cfg(test)]
mod tests {
    use super::*;

    fn stats_of(values: &[f64]) -> DimStats {
        let mut s = DimStats::default();
        values.iter().for_each(|x| s.push(*x));
        s
    }

    #[test]
    fn merge_equals_whole() {
        let values: Vec<f64> = (0..1000)
            .map(|i| ((i * 37) % 101) as f64 - 50.0 + 0.25)
            .collect();
        let whole = stats_of(&values);
        let mut merged = stats_of(&values[..333]);
        merged.merge(&stats_of(&values[333..]));
        assert_eq!(merged.count, whole.count);
        assert!((merged.mean - whole.mean).abs() < 1e-12);
        assert!((merged.m2 - whole.m2).abs() < 1e-6 * whole.m2);
        assert_eq!(merged.min, whole.min);
        assert_eq!(merged.max, whole.max);
        assert_eq!(merged.sketch, whole.sketch);
    }

    #[test]
    fn sketch_constants_follow_alpha() {
        let gamma = (1.0 + SKETCH_ALPHA) / (1.0 - SKETCH_ALPHA);
        assert!((GAMMA - gamma).abs() < 1e-15);
        assert!((INV_LOG2_GAMMA - 1.0 / gamma.log2()).abs() < 1e-9);
        // The table look-up lands in the bucket of the exact logarithm, or next to it.
        for x in [1e-6, 0.37, 1.0, 2.5, 511.0, 1e9] {
            let exact = (f64::log2(x) * INV_LOG2_GAMMA).ceil() as i32;
            assert!((Sketch::bucket(x) - exact).abs() <= 1, "{x}");
        }
    }

    #[test]
    fn moments_match_numpy_definitions() {
        let s = stats_of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert!((s.std() - 1.118_033_988_749_895).abs() < 1e-12);
    }

    #[test]
    fn quantiles_are_within_relative_accuracy() {
        let values: Vec<f64> = (1..=10_000).map(f64::from).collect();
        let s = stats_of(&values);
        for (q, expected) in [(0.01, 100.99), (0.5, 5000.5), (0.99, 9900.01)] {
            let got = s.quantile(q);
            assert!(
                (got - expected).abs() / expected < 0.011,
                "q{q}: {got} vs {expected}"
            );
        }
        let negative = stats_of(&values.iter().map(|v| -v).collect::<Vec<_>>());
        assert!((negative.quantile(0.01) + 9900.01).abs() / 9900.01 < 0.011);
        assert_eq!(stats_of(&[0.0, 0.0, 0.0]).quantile(0.5), 0.0);
    }
}
