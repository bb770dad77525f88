//! Sampling time series onto a fixed frame grid: `asof` (latest sample at or before the tick),
//! `nearest`, and `linear` (slerp for quaternions), each with the staleness of every tick.

use dpdata_schemas::config::SyncMethod;

/// One source's samples in time order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Sample times, ns, ascending.
    pub times: Vec<i64>,
    /// Row-major values, `times.len() * width`.
    pub values: Vec<f64>,
    /// Values per sample.
    pub width: usize,
    /// Where quaternions (x, y, z, w) start within a row.
    pub quaternions: Vec<usize>,
}

/// The most frames one episode may have (46 hours at 30 fps): a longer window comes from a damaged
/// or hostile time stamp, not a demonstration, and is skipped (named in the report) before its grid
/// is allocated.
pub const MAX_FRAMES: u64 = 5_000_000;

/// The frame times `t0 + k * 1e9 / fps` (integer ns) for every `k` with a time at or before `end`, or
/// the number of frames when that is more than [`MAX_FRAMES`].
pub fn grid(t0: i64, end: i64, fps: u32) -> Result<Vec<i64>, u128> {
    let span = (i128::from(end) - i128::from(t0)).max(0) as u128;
    let frames = span * u128::from(fps) / 1_000_000_000 + 1;
    if frames > u128::from(MAX_FRAMES) {
        return Err(frames);
    }
    let mut ticks = Vec::with_capacity(frames as usize);
    for k in 0..=frames as i128 {
        let tick = i128::from(t0) + k * 1_000_000_000 / i128::from(fps);
        if tick > i128::from(end) {
            break;
        }
        ticks.push(tick as i64);
    }
    Ok(ticks)
}

/// The index of the latest sample at or before `tick` (the last of equal times).
fn at_or_before(times: &[i64], tick: i64) -> Option<usize> {
    times.partition_point(|&t| t <= tick).checked_sub(1)
}

/// Which sample(s) a tick uses.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pick {
    One(usize),
    Between(usize, usize, f64),
}

fn pick(times: &[i64], tick: i64, method: SyncMethod) -> Option<(Pick, i64)> {
    let before = at_or_before(times, tick);
    let after = before.map_or(0, |b| b + 1);
    let next = (after < times.len()).then_some(after);
    match method {
        SyncMethod::Asof => before.map(|b| (Pick::One(b), tick - times[b])),
        SyncMethod::Nearest => match (before, next) {
            (Some(b), Some(n)) if times[n] - tick < tick - times[b] => {
                Some((Pick::One(n), times[n] - tick))
            }
            (Some(b), _) => Some((Pick::One(b), tick - times[b])),
            (None, Some(n)) => Some((Pick::One(n), times[n] - tick)),
            (None, None) => None,
        },
        SyncMethod::Linear => match (before, next) {
            (Some(b), _) if times[b] == tick => Some((Pick::One(b), 0)),
            (Some(b), Some(n)) => {
                let f = (tick - times[b]) as f64 / (times[n] - times[b]) as f64;
                Some((
                    Pick::Between(b, n, f),
                    (tick - times[b]).min(times[n] - tick),
                ))
            }
            (Some(b), None) => Some((Pick::One(b), tick - times[b])),
            (None, _) => None,
        },
    }
}

/// A series sampled at the ticks: values per tick and staleness (ns) per tick; `None` where a tick
/// has no sample to use (before the first sample for `asof`).
#[derive(Debug, Clone, PartialEq)]
pub struct Synced {
    /// Row-major values, `ticks * width` (rows of unusable ticks are zeros).
    pub values: Vec<f64>,
    /// Staleness per tick, ns; `None` if the tick has no sample.
    pub staleness: Vec<Option<i64>>,
}

/// Samples `series` at `ticks` with `method`.
pub fn sample(series: &Series, ticks: &[i64], method: SyncMethod) -> Synced {
    let width = series.width;
    let mut values = vec![0.0; ticks.len() * width];
    let mut staleness = Vec::with_capacity(ticks.len());
    for (i, &tick) in ticks.iter().enumerate() {
        let row = &mut values[i * width..(i + 1) * width];
        match pick(&series.times, tick, method) {
            Some((Pick::One(s), age)) => {
                row.copy_from_slice(&series.values[s * width..(s + 1) * width]);
                staleness.push(Some(age));
            }
            Some((Pick::Between(a, b, f), age)) => {
                let (ra, rb) = (
                    &series.values[a * width..(a + 1) * width],
                    &series.values[b * width..(b + 1) * width],
                );
                for d in 0..width {
                    row[d] = ra[d] + f * (rb[d] - ra[d]);
                }
                for &q in &series.quaternions {
                    if q + 4 <= width {
                        let s = slerp(&ra[q..q + 4], &rb[q..q + 4], f);
                        row[q..q + 4].copy_from_slice(&s);
                    }
                }
                staleness.push(Some(age));
            }
            None => staleness.push(None),
        }
    }
    Synced { values, staleness }
}

/// The index of the sample each tick uses (for images, which are decoded only when chosen); linear
/// falls back to nearest.
pub fn sample_indices(
    times: &[i64],
    ticks: &[i64],
    method: SyncMethod,
) -> Vec<Option<(usize, i64)>> {
    let method = match method {
        SyncMethod::Linear => SyncMethod::Nearest,
        other => other,
    };
    ticks
        .iter()
        .map(|&tick| match pick(times, tick, method) {
            Some((Pick::One(s), age)) => Some((s, age)),
            _ => None,
        })
        .collect()
}

/// Spherical linear interpolation of unit quaternions (x, y, z, w) along the shorter arc.
pub fn slerp(a: &[f64], b: &[f64], f: f64) -> [f64; 4] {
    let mut b = [b[0], b[1], b[2], b[3]];
    let mut dot: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    if dot < 0.0 {
        b.iter_mut().for_each(|v| *v = -*v);
        dot = -dot;
    }
    let mut out = [0.0; 4];
    if dot > 0.9995 {
        for i in 0..4 {
            out[i] = a[i] + f * (b[i] - a[i]);
        }
        let norm = out.iter().map(|v| v * v).sum::<f64>().sqrt();
        out.iter_mut().for_each(|v| *v /= norm);
        return out;
    }
    let theta = dot.acos();
    let (wa, wb) = (
        ((1.0 - f) * theta).sin() / theta.sin(),
        (f * theta).sin() / theta.sin(),
    );
    for i in 0..4 {
        out[i] = wa * a[i] + wb * b[i];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series() -> Series {
        Series {
            times: vec![0, 100, 200, 200, 400],
            values: vec![0.0, 1.0, 2.0, 3.0, 4.0],
            width: 1,
            quaternions: vec![],
        }
    }

    #[test]
    fn grid_is_integer_ns_and_inclusive() {
        assert_eq!(
            grid(5, 305_000_005, 10).expect("grid"),
            vec![5, 100_000_005, 200_000_005, 300_000_005]
        );
        assert_eq!(grid(0, 2, 3).expect("grid").len(), 1);
        assert_eq!(grid(0, i64::MAX, 30), Err(276_701_161_106));
        assert_eq!(
            grid(i64::MIN, i64::MAX, 1_000_000_000).expect_err("huge"),
            u128::from(u64::MAX) + 1
        );
    }

    #[test]
    fn asof_takes_the_latest_at_or_before() {
        let s = sample(&series(), &[-1, 0, 150, 200, 399], SyncMethod::Asof);
        assert_eq!(
            s.staleness,
            vec![None, Some(0), Some(50), Some(0), Some(199)]
        );
        assert_eq!(&s.values[1..], &[0.0, 1.0, 3.0, 3.0]);
    }

    #[test]
    fn nearest_prefers_the_earlier_on_ties() {
        let s = sample(&series(), &[50, 60, 300, 1000], SyncMethod::Nearest);
        assert_eq!(s.values, vec![0.0, 1.0, 3.0, 4.0]);
        assert_eq!(s.staleness, vec![Some(50), Some(40), Some(100), Some(600)]);
    }

    #[test]
    fn linear_interpolates_and_slerps_quaternions() {
        let s = sample(&series(), &[50, 300, 500], SyncMethod::Linear);
        assert_eq!(s.values, vec![0.5, 3.5, 4.0]);
        assert_eq!(s.staleness, vec![Some(50), Some(100), Some(100)]);
        let half = std::f64::consts::FRAC_1_SQRT_2;
        // identity to 90 degrees about z; the second sample is stored with its sign flipped.
        let q = Series {
            times: vec![0, 100],
            values: vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -half, -half],
            width: 4,
            quaternions: vec![0],
        };
        let s = sample(&q, &[50], SyncMethod::Linear);
        let angle = std::f64::consts::PI / 8.0;
        let expected = [0.0, 0.0, angle.sin(), angle.cos()];
        for (got, want) in s.values.iter().zip(expected) {
            assert!((got - want).abs() < 1e-12, "{:?}", s.values);
        }
    }

    #[test]
    fn image_indices_follow_the_method() {
        let picks = sample_indices(&[0, 100], &[40, 60], SyncMethod::Linear);
        assert_eq!(picks, vec![Some((0, 40)), Some((1, 40))]);
        let picks = sample_indices(&[0, 100], &[60], SyncMethod::Asof);
        assert_eq!(picks, vec![Some((0, 60))]);
    }
}
