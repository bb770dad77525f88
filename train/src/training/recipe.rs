//! The settings each network size trains well with when nothing else is given: the learning
//! rate, its warmup and the batch. `small` (and `tiny`, its smaller sibling for tests) takes the
//! Push-T recipe measured on two cores (`presets/pusht-train.toml`: lr 1e-3 reaches a mean max
//! coverage of 0.81 in 2,000 steps where diffusion_policy's 1e-4 gave 0.28 after 2,700);
//! `reference` and `paper` take diffusion_policy's own (lr 1e-4, tuned for the paper's 65.8M
//! parameters over thousands of GPU epochs).

use crate::nn::spec::Preset;

/// A preset's training defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recipe {
    /// Peak learning rate of AdamW.
    pub lr: f64,
    /// Linear warmup steps before the cosine decay (at most half a fixed-length run).
    pub warmup: usize,
    /// Chunk rows per batch.
    pub batch_size: usize,
}

impl Recipe {
    /// The training defaults of `preset`.
    pub fn of(preset: Preset) -> Recipe {
        let lr = match preset {
            Preset::Tiny | Preset::Small => 1e-3,
            Preset::Reference | Preset::Paper => 1e-4,
        };
        Recipe {
            lr,
            warmup: 500,
            batch_size: 256,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_takes_the_recipe_and_paper_the_paper() {
        assert_eq!(Recipe::of(Preset::Small).lr, 1e-3);
        assert_eq!(Recipe::of(Preset::Paper).lr, 1e-4);
        assert_eq!(Recipe::of(Preset::Paper).batch_size, 256);
    }
}
