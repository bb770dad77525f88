//! The inference flags of `sample`, `serve` and `eval`, defined once with one rule (`--ddpm`
//! replaces the DDIM steps, so the two conflict) and resolved against the run.

use dpdata_train::{Inference, Policy};

/// How a command samples a run's policy.
#[derive(Debug, Clone, clap::Args)]
pub struct InferenceArgs {
    /// Inference steps: DDIM steps for DDPM runs (default 16), iterations for CIDM runs (default
    /// 50); a run trained with a `[sampling]` config has its own default.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Ancestral DDPM over all 100 training steps instead of DDIM (DDPM runs).
    #[arg(long, conflicts_with = "steps")]
    pub ddpm: bool,
}

impl InferenceArgs {
    /// The inference these flags ask of `policy` (its run's defaults where they are silent).
    pub fn resolve(&self, policy: &Policy) -> Inference {
        policy.inference(self.ddpm, self.steps)
    }
}
