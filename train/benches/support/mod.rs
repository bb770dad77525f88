//! What the step benchmarks share: Push-T's chunk shape, the trainer's allocator, their flags,
//! medians, and the timed loop of training steps.

use std::time::Instant;

/// Steps per chunk (Push-T's Tp).
pub const HORIZON: usize = 16;
/// Values per action step (Push-T's agent target).
pub const ACTION_DIM: usize = 2;

/// The allocator training wants (per-thread heaps, freed memory kept between steps), as the dpdata
/// binary has it.
#[global_allocator]
static ALLOCATOR: dpdata_train::Allocator = dpdata_train::Allocator;

/// The value after `--name` on the command line, or `default`.
pub fn flag(name: &str, default: &str) -> String {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
        .unwrap_or_else(|| default.to_string())
}

/// The median of `values` (the upper one of an even count).
pub fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// The moments a step marks: its forward pass starts, its backward pass, its optimizer update.
pub struct Marks(Vec<Instant>);

impl Marks {
    /// Marks the start of the step's next part.
    pub fn mark(&mut self) {
        self.0.push(Instant::now());
    }
}

/// Runs `warmup + steps` training steps on one of rayon's threads (as `dpdata train` does), each
/// calling [`Marks::mark`] as its forward pass, backward pass and update start; returns the median
/// of the measured steps' whole time, forward (with the loss), backward and update, in seconds.
pub fn timed_steps(
    warmup: usize,
    steps: usize,
    mut step: impl FnMut(&mut Marks) -> dpdata_train::Result<()> + Send,
) -> dpdata_train::Result<[f64; 4]> {
    let mut times: [Vec<f64>; 4] = Default::default();
    rayon::scope(|_| -> dpdata_train::Result<()> {
        for i in 0..warmup + steps {
            let start = Instant::now();
            let mut marks = Marks(Vec::with_capacity(3));
            step(&mut marks)?;
            let end = Instant::now();
            let [forward, backward, update] = marks.0[..] else {
                panic!("a step marks its forward, backward and update starts");
            };
            if i >= warmup {
                let parts = [
                    end - start,
                    backward - forward,
                    update - backward,
                    end - update,
                ];
                for (series, part) in times.iter_mut().zip(parts) {
                    series.push(part.as_secs_f64());
                }
            }
        }
        Ok(())
    })?;
    Ok(times.map(median))
}
