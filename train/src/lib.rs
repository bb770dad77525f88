//! dpdata train: a compact Diffusion Policy trainer (CPU). ConditionalUnet1D with FiLM, defined once
//! (`spec`: shape, presets, the layer tree with every parameter's name, shape and init, the flat
//! layout), on plain buffers with a hand-written backward pass (`net`, over the gemm or OpenBLAS
//! products in `backend`, where every `unsafe` lives); the same network as a candle graph that the
//! hand-written gradients are checked against (`reference`: in tests and with the `reference` feature
//! only, never in the shipped binary);
//! the DDPM schedule with DDPM/DDIM sampling (`schedule`), DDPM and CIDM
//! objectives (`objective`), the network bound to fixed weights for sampling (`infer`), AdamW +
//! EMA (`optim`), seeded chunk batches (`data`), the loop and its checkpoints (`trainer`, `run`),
//! sampling and serving (`policy`, and serve's JSON-lines requests in `protocol`), closed-loop evaluation in the sample task (`rollout`), and the
//! image encoder of image-conditioned policies (`vision`: ResNet-18-GN or a small backbone, spatial
//! softmax, on the same plain buffers and products), the instruction as a third input
//! (`instruction`) and the fusion of the inputs by self-attention (`fusion`).
//! candle is the checkpoint and tensor layer (safetensors load and save in `weights`, `run`); no
//! candle op runs in train, sample or serve.
//!
//! How the crates depend on each other and where each kind of change goes: `ARCHITECTURE.md` at
//! the repository root.

mod backend;
pub mod data;
mod error;
pub mod fusion;
pub mod infer;
pub mod instruction;
mod model;
pub mod net;
pub mod objective;
pub mod occlusion;
pub mod optim;
pub mod policy;
pub mod protocol;
#[cfg(feature = "pusht")]
pub mod pusht_env;
#[cfg(any(test, feature = "reference"))]
pub mod reference;
pub mod rollout;
pub mod run;
pub mod schedule;
mod shards;
pub mod spec;
pub mod trainer;
pub mod vision;
pub mod weights;

pub use backend::heap::Allocator;
pub use error::{Error, Result};

pub use infer::InferenceUnet;
pub use policy::{Inference, Policy};
#[cfg(any(test, feature = "reference"))]
pub use reference::CandleUnet;
pub use spec::{Preset, UnetConfig};
pub use trainer::{train, TrainOptions, TrainSummary};

/// The process-wide settings the trainer wants, made once from `main` before any thread starts (they
/// change the environment, which is sound only while one thread runs): OpenBLAS's environment (one
/// thread, the CPU's core type: `blas.rs`), and the library opened.
///
/// Without it everything still works: OpenBLAS with its own kernel choice.
pub fn prepare_process() {
    backend::blas::set_environment();
    backend::blas::Blas::get();
}
