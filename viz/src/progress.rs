//! Logging progress: a bar on a terminal, a line per tenth of the work otherwise (both on stderr).

use std::io::IsTerminal;

/// Progress over a known number of frames.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    what: String,
    total: u64,
    done: u64,
    next_line: u64,
}

impl Progress {
    /// Starts progress over `total` frames of `what` (for example `logging demos`).
    pub fn new(what: &str, total: usize) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{msg} [{bar:30}] {pos}/{len} frames {per_sec} eta {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar.set_message(what.to_string());
            bar
        });
        Progress {
            bar,
            what: what.to_string(),
            total: total as u64,
            done: 0,
            next_line: 0,
        }
    }

    /// Counts `frames` more frames as done.
    pub fn add(&mut self, frames: usize) {
        self.done += frames as u64;
        match &self.bar {
            Some(bar) => bar.set_position(self.done),
            None if self.done >= self.next_line => {
                eprintln!("{}: {}/{} frames", self.what, self.done, self.total);
                self.next_line = self.done + (self.total / 10).max(1);
            }
            None => {}
        }
    }

    /// Clears the bar.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
