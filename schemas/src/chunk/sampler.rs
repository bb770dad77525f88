//! Window indices exactly as diffusion_policy's `SequenceSampler` (`create_indices`, `sample_sequence`).

/// One training window: rows of the concatenated buffer and where they land in the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Episode the window belongs to (position in the episode list).
    pub episode: usize,
    /// First buffer row copied, inclusive.
    pub buffer_start: usize,
    /// Last buffer row copied, exclusive.
    pub buffer_end: usize,
    /// Window row receiving `buffer_start`; rows before it repeat it.
    pub sample_start: usize,
    /// Window row after the last real one; rows from it on repeat `buffer_end - 1`.
    pub sample_end: usize,
}

impl Window {
    /// The buffer row of each of the `horizon` window rows (edge frames repeated) and whether it is padding.
    pub fn rows(&self, horizon: usize) -> impl Iterator<Item = (usize, bool)> + '_ {
        (0..horizon).map(move |k| {
            if k < self.sample_start {
                (self.buffer_start, true)
            } else if k >= self.sample_end {
                (self.buffer_end - 1, true)
            } else {
                (self.buffer_start + (k - self.sample_start), false)
            }
        })
    }
}

/// All windows of length `horizon` over episodes of `lengths`, concatenated in order, with
/// `pad_before`/`pad_after` clamped to `0..horizon` as diffusion_policy does.
pub fn create_indices(
    lengths: &[usize],
    horizon: usize,
    pad_before: usize,
    pad_after: usize,
) -> Vec<Window> {
    let pad_before = pad_before.min(horizon.saturating_sub(1)) as i64;
    let pad_after = pad_after.min(horizon.saturating_sub(1)) as i64;
    let h = horizon as i64;
    let mut windows = Vec::new();
    let mut start = 0i64;
    for (episode, &length) in lengths.iter().enumerate() {
        let l = length as i64;
        for idx in -pad_before..(l - h + pad_after + 1) {
            let buffer_start = idx.max(0) + start;
            let buffer_end = (idx + h).min(l) + start;
            let sample_start = buffer_start - (idx + start);
            let sample_end = h - ((idx + h + start) - buffer_end);
            windows.push(Window {
                episode,
                buffer_start: buffer_start as usize,
                buffer_end: buffer_end as usize,
                sample_start: sample_start as usize,
                sample_end: sample_end as usize,
            });
        }
        start += l;
    }
    windows
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_worked_pusht_example() {
        // diffusion_policy episode 0 of Push-T: L=161, H=16, pad_before=1, pad_after=7.
        let windows = create_indices(&[161], 16, 1, 7);
        assert_eq!(windows.len(), 161 - 7);
        let first = windows[0];
        let bounds = |w: &Window| (w.buffer_start, w.buffer_end, w.sample_start, w.sample_end);
        assert_eq!(bounds(&first), (0, 15, 1, 16));
        let rows: Vec<usize> = first.rows(16).map(|(r, _)| r).collect();
        assert_eq!(&rows[..3], &[0, 0, 1]);
        let last = windows[windows.len() - 1];
        assert_eq!(bounds(&last), (152, 161, 0, 9));
        let pads: Vec<bool> = last.rows(16).map(|(_, p)| p).collect();
        assert_eq!(pads.iter().filter(|p| **p).count(), 7);
        assert_eq!(last.rows(16).last(), Some((160, true)));
    }

    #[test]
    fn offsets_follow_earlier_episodes_and_short_episodes_give_none() {
        let windows = create_indices(&[10, 3, 20], 16, 1, 7);
        // L - 7 windows per episode, clipped at 0.
        assert_eq!(windows.iter().filter(|w| w.episode == 0).count(), 3);
        assert_eq!(windows.iter().filter(|w| w.episode == 1).count(), 0);
        assert_eq!(windows.iter().filter(|w| w.episode == 2).count(), 13);
        let third = windows.iter().find(|w| w.episode == 2).expect("episode 2");
        assert_eq!(third.buffer_start, 13);
    }
}
