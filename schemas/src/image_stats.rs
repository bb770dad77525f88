//! Per-channel image statistics of an episode's frames, sampled as LeRobot samples them.

use dpdata_media::images::decode;

use crate::frames::Frames;
use crate::stats::VectorStats;
use crate::Result;

/// LeRobot's `estimate_num_samples`: about 100 frames for short episodes, `len^0.75` for long ones.
pub fn sample_count(length: usize) -> usize {
    let power = (length as f64).powf(0.75) as usize;
    length.min(100).max(power.min(10_000))
}

/// LeRobot's sampled frame indices: `round(linspace(0, len - 1, n))`.
pub fn sample_indices(length: usize) -> Vec<usize> {
    let n = sample_count(length);
    if n <= 1 {
        return vec![0; n.min(length)];
    }
    (0..n)
        .map(|i| ((i as f64) * (length - 1) as f64 / (n - 1) as f64).round_ties_even() as usize)
        .collect()
}

/// Per-channel stats of sampled frames in [0, 1] (values / 255), computed exactly from 256-bin
/// histograms. `count` is the number of sampled frames, as LeRobot reports it.
pub fn channel_stats(frames: Frames, channels: u32, context: &str) -> Result<(VectorStats, u64)> {
    let c = channels as usize;
    let mut histograms = vec![[0u64; 256]; c];
    let sampled = sample_indices(frames.len());
    let mut scratch = Vec::new();
    for &i in &sampled {
        let frame = frames.with(i, &mut scratch, |bytes| {
            Ok(decode(bytes, &format!("{context}, frame {i}"))?)
        })?;
        let step = if frame.width.max(frame.height) >= 300 {
            (frame.width.max(frame.height) / 150) as usize
        } else {
            1
        };
        let (w, fc) = (frame.width as usize, frame.channels as usize);
        if step == 1 && fc == c {
            // Every pixel: one pass, channel by channel.
            for (channel, histogram) in histograms.iter_mut().enumerate() {
                for v in frame.pixels.iter().skip(channel).step_by(c) {
                    histogram[*v as usize] += 1;
                }
            }
            continue;
        }
        for line in frame.pixels.chunks_exact(w * fc).step_by(step) {
            for pixel in line.chunks_exact(fc).step_by(step) {
                for (h, v) in histograms.iter_mut().zip(pixel) {
                    h[*v as usize] += 1;
                }
            }
        }
    }
    let mut stats = VectorStats::new(c);
    for (dim, histogram) in stats.dims.iter_mut().zip(&histograms) {
        for (value, count) in histogram.iter().enumerate() {
            dim.push_repeated(value as f64 / 255.0, *count);
        }
    }
    Ok((stats, sampled.len() as u64))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpdata_media::images::encode_png;

    #[test]
    fn sampling_follows_lerobot() {
        assert_eq!(sample_count(50), 50);
        assert_eq!(sample_count(300), 100);
        assert_eq!(sample_count(479), 102);
        assert_eq!(sample_count(1000), 177);
        let idx = sample_indices(479);
        assert_eq!((idx[0], idx[1], idx[101]), (0, 5, 478));
    }

    #[test]
    fn channel_stats_are_exact() {
        let frames: Vec<Vec<u8>> = [0u8, 255]
            .iter()
            .map(|v| encode_png(&[*v, 0, 51, *v, 0, 51], 2, 1, 3).expect("png"))
            .collect();
        let (stats, count) = channel_stats(Frames::Held(&frames), 3, "test").expect("stats");
        assert_eq!(count, 2);
        assert_eq!(stats.dims[0].mean, 0.5);
        assert_eq!(stats.dims[1].max, 0.0);
        assert!((stats.dims[2].mean - 0.2).abs() < 1e-12);
    }
}
