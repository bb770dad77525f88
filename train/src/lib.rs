//! Layer 3 of dpdata: a compact Diffusion Policy trainer (CPU), over the foundation crates.
//! Holds, by concern: `backend` (the numeric kernels, every `unsafe`), `nn` (the U-Net defined
//! once and run with its hand-written backward pass, the image encoders, the fusion), `training`
//! (batches, objectives, AdamW + EMA, the loop, run folders), `eval` (sampling, serving,
//! rollouts) and `reference` (the same U-Net as a candle graph, for the parity tests and the
//! `reference` feature only, never in the shipped binary). candle is otherwise only the
//! checkpoint layer (safetensors in `nn::weights`, `training::run`): no candle op runs in train,
//! sample or serve.
//!
//! How the crates depend on each other and where each kind of change goes: `ARCHITECTURE.md` at
//! the repository root.

mod backend;
mod error;
pub mod eval;
pub mod nn;
#[cfg(any(test, feature = "reference"))]
pub mod reference;
pub mod training;

pub use backend::heap::{return_freed_memory_soon, Allocator};
pub use error::{Error, Result, SimulatorError};

pub use eval::policy::{Inference, Policy};
pub use nn::infer::InferenceUnet;
pub use nn::spec::{Preset, UnetConfig};
#[cfg(any(test, feature = "reference"))]
pub use reference::CandleUnet;
pub use training::trainer::{train, TrainOptions, TrainSummary};

/// The process-wide settings the trainer wants, made once from `main` before any thread starts (they
/// change the environment, which is sound only while one thread runs): OpenBLAS's environment (one
/// thread, the CPU's core type: `blas.rs`), and the library opened.
///
/// Without it everything still works: OpenBLAS with its own kernel choice.
pub fn prepare_process() {
    backend::blas::set_environment();
    backend::blas::Blas::get();
}
