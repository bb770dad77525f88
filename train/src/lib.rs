//! dpdata train: a compact Diffusion Policy trainer on candle (CPU). ConditionalUnet1D with FiLM
//! (`unet`, `layers`, `mish`), the DDPM schedule with DDPM/DDIM sampling (`schedule`), DDPM and CIDM
//! objectives (`objective`), the sampling forward pass on plain buffers (`infer`), AdamW + EMA (`optim`), seeded chunk batches (`data`), the loop and its
//! checkpoints (`trainer`, `run`), sampling and serving (`policy`), and closed-loop evaluation in
//! the sample task (`rollout`).

mod cpu;
pub mod data;
mod error;
mod fused;
pub mod infer;
pub mod layers;
mod mish;
pub mod objective;
pub mod optim;
pub mod policy;
pub mod rollout;
pub mod run;
pub mod schedule;
pub mod trainer;
pub mod unet;
pub mod weights;

pub use error::{Error, Result};
pub use infer::InferenceUnet;
pub use policy::{Inference, Policy};
pub use trainer::{train, TrainOptions, TrainSummary};
pub use unet::{Preset, Unet, UnetConfig};
