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

/// The frame period at `fps`, ns (at least 1: a config may ask for more than 1e9 frames per second).
pub fn period_ns(fps: u32) -> i64 {
    (1_000_000_000 / i64::from(fps.max(1))).max(1)
}

/// Frame times that follow a reference feature's messages.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReferenceTicks {
    /// One time per frame, ascending: a reference message's time, or the expected time where none was near.
    pub ticks: Vec<i64>,
    /// Per frame: no reference message was within half a period of the expected time.
    pub missing: Vec<bool>,
}

/// The frames of `[start, end]` at the messages of a reference feature (times ascending), resampled to
/// `fps`. The first frame is the first message at or after `start - period / 2`; each next frame is the
/// message nearest to the expected time, one period on, within half a period of it (none there: a
/// missing frame at the expected time). The expected time then moves a tenth of the way toward the
/// message taken, so the frames follow a reference clock that wanders or runs up to 5 % off the fps,
/// while a faster topic (a 30 Hz camera at 10 fps) gives every third message. Err: the number of
/// frames, when more than [`MAX_FRAMES`].
pub fn reference_ticks(
    times: &[i64],
    start: i64,
    end: i64,
    fps: u32,
) -> Result<ReferenceTicks, u128> {
    let period = i128::from(period_ns(fps));
    let half = period / 2;
    let (start, end) = (i128::from(start), i128::from(end));
    let mut cursor = times.partition_point(|&t| i128::from(t) < start - half);
    let mut out = ReferenceTicks::default();
    let Some(&first) = times.get(cursor) else {
        return Ok(out);
    };
    let last = i128::from(times[times.len() - 1]).min(end + half);
    let span = (last - i128::from(first)).max(0) as u128;
    let frames = span / period as u128 + 2;
    if frames > u128::from(MAX_FRAMES) {
        return Err(frames);
    }
    let mut expected = i128::from(first);
    while expected - half <= last {
        while cursor < times.len() && i128::from(times[cursor]) < expected - half {
            cursor += 1;
        }
        let mut best: Option<usize> = None;
        let mut at = cursor;
        while at < times.len() && i128::from(times[at]) < expected + half {
            let distance = (i128::from(times[at]) - expected).abs();
            if best.is_none_or(|b| distance < (i128::from(times[b]) - expected).abs()) {
                best = Some(at);
            }
            at += 1;
        }
        match best {
            Some(b) => {
                let error = i128::from(times[b]) - expected;
                out.ticks.push(times[b]);
                out.missing.push(false);
                cursor = times.partition_point(|&t| t <= times[b]);
                expected += period + error / 10;
            }
            None => {
                out.ticks.push(expected as i64);
                out.missing.push(true);
                expected += period;
            }
        }
        if out.ticks.len() as u64 > MAX_FRAMES {
            return Err(out.ticks.len() as u128);
        }
    }
    Ok(out)
}

/// The most candidate phases and ticks [`least_stale_phase`] weighs (evenly chosen beyond that).
const PHASE_CANDIDATES: usize = 256;
const PHASE_TICKS: usize = 2048;

/// The offset in `[0, period)` from `t0` at which a fixed grid over `[t0, end]` gives the least
/// staleness summed over `sources` (sample times, ascending, and method); a tick without a sample
/// counts a full period. The candidates are the offsets of the sources' sample times within a period
/// (where each source's staleness is least), at most [`PHASE_CANDIDATES`] of them, weighed on at most
/// [`PHASE_TICKS`] ticks; ties go to the earliest.
pub fn least_stale_phase(sources: &[(&[i64], SyncMethod)], t0: i64, end: i64, fps: u32) -> i64 {
    let period = period_ns(fps);
    let mut offsets: Vec<i64> = sources
        .iter()
        .flat_map(|(times, _)| times.iter())
        .filter(|&&t| t >= t0 && t <= end)
        .map(|&t| ((i128::from(t) - i128::from(t0)).rem_euclid(i128::from(period))) as i64)
        .chain([0])
        .collect();
    offsets.sort_unstable();
    offsets.dedup();
    let candidates: Vec<i64> = if offsets.len() > PHASE_CANDIDATES {
        (0..PHASE_CANDIDATES)
            .map(|i| offsets[i * offsets.len() / PHASE_CANDIDATES])
            .collect()
    } else {
        offsets
    };
    let cost = |offset: i64| -> i128 {
        let Ok(ticks) = grid(t0.saturating_add(offset), end, fps) else {
            return i128::MAX;
        };
        let stride = ticks.len().div_ceil(PHASE_TICKS).max(1);
        let mut total = 0i128;
        for &tick in ticks.iter().step_by(stride) {
            for &(times, method) in sources {
                total += pick(times, tick, one_sample(method))
                    .map_or(i128::from(period), |(_, age)| i128::from(age));
            }
        }
        // Per tick weighed, so a later phase that loses the last tick is not favoured for it.
        total * 1_000_000 / (ticks.len().div_ceil(stride).max(1) as i128)
    };
    let mut best = (i128::MAX, 0);
    for offset in candidates {
        let c = cost(offset);
        if c < best.0 {
            best = (c, offset);
        }
    }
    best.1
}

/// The median of `values` (the mean of the middle two for an even count); `None` when empty.
pub fn median(values: &mut [i64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_unstable();
    let mid = values.len() / 2;
    Some(if values.len() % 2 == 1 {
        values[mid] as f64
    } else {
        (values[mid - 1] as f64 + values[mid] as f64) / 2.0
    })
}

/// `method` where a tick takes one sample: `linear` falls back to `nearest`.
fn one_sample(method: SyncMethod) -> SyncMethod {
    match method {
        SyncMethod::Linear => SyncMethod::Nearest,
        other => other,
    }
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
    let method = one_sample(method);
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

    const MS: i64 = 1_000_000;

    #[test]
    fn reference_frames_resample_a_faster_topic_and_follow_a_wandering_clock() {
        // A 30 Hz camera at 10 fps: every third message.
        let camera: Vec<i64> = (0..=90).map(|k| k * 33_333_333).collect();
        let frames = reference_ticks(&camera, 0, camera[90], 10).expect("frames");
        assert_eq!(
            frames.ticks,
            (0..=30).map(|k| camera[3 * k]).collect::<Vec<_>>()
        );
        assert!(frames.missing.iter().all(|m| !m));
        // A 10 Hz loop running 3 % slow with +-2 ms jitter: every message, none missing.
        let slow: Vec<i64> = (0..200)
            .map(|k| k * 103 * MS + [-2, 1, 2, -1, 0][k as usize % 5] * MS)
            .collect();
        let frames = reference_ticks(&slow, 0, slow[199], 10).expect("frames");
        assert_eq!(frames.ticks, slow);
        // 15 Hz at 10 fps keeps the fps: 3 s give 31 frames.
        let fifteen: Vec<i64> = (0..46).map(|k| k * 66_666_667).collect();
        let frames = reference_ticks(&fifteen, 0, fifteen[45], 10).expect("frames");
        assert_eq!(frames.ticks.len(), 31, "{:?}", frames.ticks);
        // A dropout: a missing frame at the expected time, then the messages again.
        let mut dropout: Vec<i64> = (0..10).map(|k| k * 100 * MS).collect();
        dropout.remove(5);
        let frames = reference_ticks(&dropout, 0, 900 * MS, 10).expect("frames");
        assert_eq!(frames.ticks[4..7], [400 * MS, 500 * MS, 600 * MS]);
        assert_eq!(frames.missing, (0..10).map(|k| k == 5).collect::<Vec<_>>());
        // Messages before start - period / 2 are not frames; a damaged stamp is refused by size.
        let frames = reference_ticks(&camera, 60 * MS, camera[90], 10).expect("frames");
        assert_eq!(frames.ticks[0], camera[1]);
        assert!(reference_ticks(&[0, i64::MAX], 0, i64::MAX, 30).is_err());
        // Past 1e9 fps the period is 1 ns, not 0: no division by zero, no endless loop.
        assert!(reference_ticks(&camera, 0, camera[90], u32::MAX).is_err());
        let short = [0, 10, 20];
        let frames = reference_ticks(&short, 0, 20, u32::MAX).expect("21 frames of 1 ns");
        assert_eq!(frames.ticks.len(), 21);
        assert_eq!(
            reference_ticks(&[], 0, 10, 30),
            Ok(ReferenceTicks::default())
        );
    }

    #[test]
    fn the_least_stale_phase_puts_ticks_after_each_steps_messages() {
        // `a` is stamped 3 ms after `b` in each step, its first message 3 ms early (jitter): a grid
        // from the latest first message (3 ms) puts every later tick just before `a`'s message.
        let a: Vec<i64> = (0..20)
            .map(|k| k * 100 * MS + if k == 0 { 3 } else { 6 } * MS)
            .collect();
        let b: Vec<i64> = (0..20).map(|k| k * 100 * MS + 2 * MS).collect();
        let sources = [(&a[..], SyncMethod::Asof), (&b[..], SyncMethod::Asof)];
        let phase = least_stale_phase(&sources, 3 * MS, 1_902 * MS, 10);
        assert_eq!(phase, 3 * MS);
        let ticks = grid(3 * MS + phase, 1_902 * MS, 10).expect("grid");
        let picks = sample_indices(&a, &ticks, SyncMethod::Asof);
        assert_eq!(picks[0], Some((0, 3 * MS)));
        assert!(picks
            .iter()
            .enumerate()
            .skip(1)
            .all(|(k, p)| *p == Some((k, 0))));
        // The start phase pairs `a` with the step before from the second tick on.
        let start = sample_indices(
            &a,
            &grid(3 * MS, 1_902 * MS, 10).expect("grid"),
            SyncMethod::Asof,
        );
        assert_eq!(start[1], Some((0, 100 * MS)));
        assert_eq!(
            least_stale_phase(&sources, 3 * MS, 3 * MS + 10, u32::MAX),
            0
        );
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&mut [5, 1, 3]), Some(3.0));
        assert_eq!(median(&mut [4, 1, 3, 2]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }

    #[test]
    fn image_indices_follow_the_method() {
        let picks = sample_indices(&[0, 100], &[40, 60], SyncMethod::Linear);
        assert_eq!(picks, vec![Some((0, 40)), Some((1, 40))]);
        let picks = sample_indices(&[0, 100], &[60], SyncMethod::Asof);
        assert_eq!(picks, vec![Some((0, 60))]);
    }
}
