//! Behaviour modes: k-means (k-means++ seeding, seeded) over fixed-length trajectories, with k chosen
//! by the silhouette score, plus the per-step spread of a set of trajectories. Used for the modes of
//! sampled action chunks, of demonstrations (coverage) and of synthetic demos.

use serde::{Deserialize, Serialize};

use dpdata_core::rng::Rng;

/// The smallest mean silhouette that counts as more than one mode.
pub const MIN_SILHOUETTE: f64 = 0.5;
/// k-means restarts per k.
const RESTARTS: usize = 4;
/// Lloyd iterations per restart.
const ITERATIONS: usize = 50;

/// A clustering of trajectories into modes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Modes {
    /// Number of modes.
    pub count: usize,
    /// Share of the trajectories in each mode, largest first.
    pub shares: Vec<f64>,
    /// The mode of each trajectory (0 is the largest mode).
    pub labels: Vec<usize>,
    /// Mean silhouette of the chosen clustering (0 for a single mode).
    pub silhouette: f64,
}

fn squared_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
}

/// One k-means run: labels and the within-cluster sum of squares.
fn kmeans(points: &[Vec<f64>], k: usize, rng: &mut Rng) -> (Vec<usize>, f64) {
    let n = points.len();
    let mut centers = vec![points[(rng.next_u64() % n as u64) as usize].clone()];
    while centers.len() < k {
        let weights: Vec<f64> = points
            .iter()
            .map(|p| {
                centers
                    .iter()
                    .map(|c| squared_distance(p, c))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let total: f64 = weights.iter().sum();
        let mut target = rng.uniform() * total;
        let mut chosen = n - 1;
        for (i, w) in weights.iter().enumerate() {
            if target < *w {
                chosen = i;
                break;
            }
            target -= w;
        }
        centers.push(points[chosen].clone());
    }
    let mut labels = vec![0; n];
    for _ in 0..ITERATIONS {
        let mut changed = false;
        for (i, p) in points.iter().enumerate() {
            let best = (0..k)
                .min_by(|a, b| {
                    squared_distance(p, &centers[*a]).total_cmp(&squared_distance(p, &centers[*b]))
                })
                .unwrap_or(0);
            changed |= labels[i] != best;
            labels[i] = best;
        }
        for (c, center) in centers.iter_mut().enumerate() {
            let members: Vec<&Vec<f64>> = points
                .iter()
                .zip(&labels)
                .filter(|(_, l)| **l == c)
                .map(|(p, _)| p)
                .collect();
            if members.is_empty() {
                continue;
            }
            for (d, v) in center.iter_mut().enumerate() {
                *v = members.iter().map(|m| m[d]).sum::<f64>() / members.len() as f64;
            }
        }
        if !changed {
            break;
        }
    }
    let inertia = points
        .iter()
        .zip(&labels)
        .map(|(p, l)| squared_distance(p, &centers[*l]))
        .sum();
    (labels, inertia)
}

/// Mean silhouette of a labelling (Euclidean).
fn silhouette(points: &[Vec<f64>], labels: &[usize], k: usize) -> f64 {
    let n = points.len();
    let mut total = 0.0;
    for i in 0..n {
        let mut sums = vec![0.0; k];
        let mut counts = vec![0usize; k];
        for j in 0..n {
            if i != j {
                sums[labels[j]] += squared_distance(&points[i], &points[j]).sqrt();
                counts[labels[j]] += 1;
            }
        }
        let own = labels[i];
        if counts[own] == 0 {
            continue;
        }
        let a = sums[own] / counts[own] as f64;
        let b = (0..k)
            .filter(|c| *c != own && counts[*c] > 0)
            .map(|c| sums[c] / counts[c] as f64)
            .fold(f64::INFINITY, f64::min);
        if b.is_finite() && a.max(b) > 0.0 {
            total += (b - a) / a.max(b);
        }
    }
    total / n as f64
}

/// The best of [`RESTARTS`] k-means runs with `k` clusters and its mean silhouette.
fn best_of(points: &[Vec<f64>], k: usize, seed: u64) -> (Vec<usize>, f64) {
    let mut rng = Rng::new(seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let (labels, _) = (0..RESTARTS)
        .map(|_| kmeans(points, k, &mut rng))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or_default();
    let score = silhouette(points, &labels, k);
    (labels, score)
}

/// Clusters `points` (equal-length vectors) into 1..=`max_k` modes, seeded by `seed`: the k with the
/// best mean silhouette wins if it reaches [`MIN_SILHOUETTE`], otherwise everything is one mode.
pub fn cluster(points: &[Vec<f64>], max_k: usize, seed: u64) -> Modes {
    let n = points.len();
    let best = (2..=max_k.min(n.saturating_sub(1)))
        .map(|k| (k, best_of(points, k, seed)))
        .fold(
            None::<(usize, (Vec<usize>, f64))>,
            |best, next| match best {
                Some(b) if b.1 .1 >= next.1 .1 => Some(b),
                _ => Some(next),
            },
        );
    match best.filter(|b| b.1 .1 >= MIN_SILHOUETTE) {
        Some((k, (labels, score))) => ranked(&labels, k, score),
        None => single(n),
    }
}

/// Clusters `points` into exactly `k` modes (fewer when there are fewer distinct points), seeded by
/// `seed`, whatever the silhouette.
pub fn cluster_into(points: &[Vec<f64>], k: usize, seed: u64) -> Modes {
    let n = points.len();
    if k < 2 || n < 2 {
        return single(n);
    }
    let (labels, score) = best_of(points, k.min(n), seed);
    ranked(&labels, k.min(n), score)
}

fn single(n: usize) -> Modes {
    Modes {
        count: usize::from(n > 0),
        shares: if n > 0 { vec![1.0] } else { Vec::new() },
        labels: vec![0; n],
        silhouette: 0.0,
    }
}

/// Relabels clusters by size, largest first (ties by first appearance), so labels are stable.
fn ranked(labels: &[usize], k: usize, score: f64) -> Modes {
    let n = labels.len();
    let mut sizes: Vec<(usize, usize)> = (0..k)
        .map(|c| (c, labels.iter().filter(|l| **l == c).count()))
        .filter(|(_, size)| *size > 0)
        .collect();
    sizes.sort_by(|a, b| {
        b.1.cmp(&a.1).then_with(|| {
            let first = |c: usize| labels.iter().position(|l| *l == c);
            first(a.0).cmp(&first(b.0))
        })
    });
    let rank = |c: usize| sizes.iter().position(|(s, _)| *s == c).unwrap_or(0);
    Modes {
        count: sizes.len(),
        shares: sizes.iter().map(|(_, s)| *s as f64 / n as f64).collect(),
        labels: labels.iter().map(|l| rank(*l)).collect(),
        silhouette: score,
    }
}

/// The mean of each mode's points (`count` modes; an empty mode's centre is empty).
pub fn centres(points: &[Vec<f64>], labels: &[usize], count: usize) -> Vec<Vec<f64>> {
    (0..count)
        .map(|mode| {
            let members: Vec<&Vec<f64>> = points
                .iter()
                .zip(labels)
                .filter(|(_, l)| **l == mode)
                .map(|(p, _)| p)
                .collect();
            let Some(first) = members.first() else {
                return Vec::new();
            };
            (0..first.len())
                .map(|d| members.iter().map(|m| m[d]).sum::<f64>() / members.len() as f64)
                .collect()
        })
        .collect()
}

/// Euclidean distance between two points of the same length.
pub fn distance(a: &[f64], b: &[f64]) -> f64 {
    squared_distance(a, b).sqrt()
}

/// The centre nearest to `point` and its distance (`None` without a non-empty centre of its length).
pub fn nearest(point: &[f64], centres: &[Vec<f64>]) -> Option<(usize, f64)> {
    centres
        .iter()
        .enumerate()
        .filter(|(_, c)| c.len() == point.len())
        .map(|(i, c)| (i, distance(point, c)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// `H / log K` of mode shares over `K = shares.len()` modes (0 for a single mode).
pub fn normalized_entropy(shares: &[f64]) -> f64 {
    if shares.len() < 2 {
        return 0.0;
    }
    let h: f64 = shares
        .iter()
        .filter(|s| **s > 0.0)
        .map(|s| -s * s.ln())
        .sum();
    h / (shares.len() as f64).ln()
}

/// A path resampled at `n` evenly spaced times (linear interpolation), flattened.
pub fn resample(points: &[Vec<f32>], n: usize) -> Vec<f64> {
    let Some(first) = points.first() else {
        return Vec::new();
    };
    let mut out = Vec::with_capacity(n * first.len());
    for i in 0..n {
        let t = if n > 1 {
            i as f64 * (points.len() - 1) as f64 / (n - 1) as f64
        } else {
            0.0
        };
        let lo = (t.floor() as usize).min(points.len() - 1);
        let hi = (lo + 1).min(points.len() - 1);
        let f = t - lo as f64;
        out.extend(
            points[lo]
                .iter()
                .zip(&points[hi])
                .map(|(a, b)| *a as f64 * (1.0 - f) + *b as f64 * f),
        );
    }
    out
}

/// Per-step, per-dim standard deviation (population) of trajectories of `steps x dim` values.
pub fn spread(trajectories: &[Vec<f64>], dim: usize) -> Vec<Vec<f64>> {
    let Some(first) = trajectories.first() else {
        return Vec::new();
    };
    let n = trajectories.len() as f64;
    (0..first.len() / dim.max(1))
        .map(|step| {
            (0..dim)
                .map(|d| {
                    let i = step * dim + d;
                    let mean = trajectories.iter().map(|t| t[i]).sum::<f64>() / n;
                    (trajectories
                        .iter()
                        .map(|t| (t[i] - mean).powi(2))
                        .sum::<f64>()
                        / n)
                        .sqrt()
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_interpolates_evenly_in_time() {
        let path = vec![vec![0.0f32, 0.0], vec![1.0, 2.0], vec![2.0, 0.0]];
        assert_eq!(
            resample(&path, 5),
            vec![0.0, 0.0, 0.5, 1.0, 1.0, 2.0, 1.5, 1.0, 2.0, 0.0]
        );
        assert_eq!(resample(&path, 1), vec![0.0, 0.0]);
        assert!(resample(&[], 4).is_empty());
    }

    fn blob(center: f64, count: usize, rng: &mut Rng) -> Vec<Vec<f64>> {
        (0..count)
            .map(|_| (0..6).map(|_| center + 0.05 * rng.normal()).collect())
            .collect()
    }

    #[test]
    fn two_separated_groups_are_two_modes_with_their_shares() {
        let mut rng = Rng::new(5);
        let mut points = blob(-1.0, 30, &mut rng);
        points.extend(blob(1.0, 10, &mut rng));
        let modes = cluster(&points, 4, 0);
        assert_eq!(modes.count, 2);
        assert_eq!(modes.shares, vec![0.75, 0.25]);
        assert!(modes.labels[..30].iter().all(|l| *l == 0));
        assert!(modes.labels[30..].iter().all(|l| *l == 1));
        assert!(modes.silhouette > 0.9);
        assert_eq!(cluster(&points, 4, 0), modes);
    }

    #[test]
    fn a_fixed_count_splits_one_blob_and_centres_are_member_means() {
        let mut rng = Rng::new(9);
        let mut points = blob(-1.0, 20, &mut rng);
        points.extend(blob(1.0, 20, &mut rng));
        let modes = cluster_into(&points, 2, 3);
        assert_eq!(modes.count, 2);
        let centres = centres(&points, &modes.labels, 2);
        for (mode, centre) in centres.iter().enumerate() {
            let side = if modes.labels[0] == mode { -1.0 } else { 1.0 };
            assert!(centre.iter().all(|v| (v - side).abs() < 0.05), "{centre:?}");
        }
        let (mode, d) = nearest(&[1.0; 6], &centres).expect("a centre");
        assert_eq!(mode, modes.labels[39]);
        assert!(d < 0.1);
        assert!((normalized_entropy(&[0.5, 0.5]) - 1.0).abs() < 1e-12);
        assert!((normalized_entropy(&[0.75, 0.25]) - 0.811_278).abs() < 1e-6);
        assert_eq!(normalized_entropy(&[1.0]), 0.0);
        assert_eq!(normalized_entropy(&[1.0, 0.0]), 0.0);
    }

    #[test]
    fn one_blob_is_one_mode_and_spread_is_the_std() {
        let mut rng = Rng::new(9);
        let points = blob(0.0, 40, &mut rng);
        let modes = cluster(&points, 4, 0);
        assert_eq!((modes.count, modes.shares.clone()), (1, vec![1.0]));
        let s = spread(&[vec![0.0, 1.0, 2.0, 3.0], vec![2.0, 1.0, 2.0, 5.0]], 2);
        assert_eq!(s, vec![vec![1.0, 0.0], vec![0.0, 1.0]]);
    }
}
