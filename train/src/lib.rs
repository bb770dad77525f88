//! dpdata train: a compact Diffusion Policy trainer (CPU). ConditionalUnet1D with FiLM on plain
//! buffers with a hand-written backward pass (`net`, over the gemm kernels in `kernels`), the same
//! network as a candle graph that the hand-written gradients are checked against (`unet`,
//! `layers`, `mish`), the DDPM schedule with DDPM/DDIM sampling (`schedule`), DDPM and CIDM
//! objectives (`objective`), the network bound to fixed weights for sampling (`infer`), AdamW +
//! EMA (`optim`), seeded chunk batches (`data`), the loop and its checkpoints (`trainer`, `run`),
//! sampling and serving (`policy`), and closed-loop evaluation in the sample task (`rollout`).
//! candle holds the tensors and reads and writes the safetensors files.

mod blas;
mod cpu;
pub mod data;
mod error;
mod fused;
mod heap;
pub mod infer;
mod kernels;
pub mod layers;
mod mish;
pub mod net;
pub mod objective;
pub mod optim;
pub mod policy;
#[cfg(feature = "pusht")]
pub mod pusht_env;
pub mod rollout;
pub mod run;
pub mod schedule;
mod simd;
pub mod trainer;
pub mod unet;
pub mod weights;

pub use error::{Error, Result};
pub use infer::InferenceUnet;
pub use policy::{Inference, Policy};
pub use trainer::{train, TrainOptions, TrainSummary};
pub use unet::{Preset, Unet, UnetConfig};
