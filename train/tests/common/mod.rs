//! What the parity tests share: the golden files' folder, a tensor's values, relative L2.

use std::path::PathBuf;

use candle_core::Tensor;

/// The golden file `name` (`train/tests/goldens`).
pub fn golden(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/goldens")
        .join(name)
}

/// Every value of `t`, flat.
pub fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .expect("values")
}

/// `|actual - expected| / |expected|`.
pub fn relative_l2(actual: &[f32], expected: &[f32]) -> f64 {
    assert_eq!(actual.len(), expected.len());
    let diff: f64 = actual
        .iter()
        .zip(expected)
        .map(|(a, e)| f64::from(a - e).powi(2))
        .sum();
    let norm: f64 = expected.iter().map(|e| f64::from(*e).powi(2)).sum();
    (diff / norm.max(1e-30)).sqrt()
}
