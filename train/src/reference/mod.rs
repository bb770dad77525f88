//! The reference U-Net: the same ConditionalUnet1D as `net`, built from candle ops, which the
//! hand-written forward and backward passes are checked against (tests and the `reference`
//! feature only, so never in the shipped binary). `unet` (the network, [`CandleUnet`]), `layers`
//! (its channels-last layers), `fused` (im2col and GroupNorm as fused candle ops), `mish`, `cpu`
//! (the f32 data of CPU tensors inside custom ops).

mod cpu;
mod fused;
pub mod layers;
mod mish;
pub mod unet;

pub use unet::CandleUnet;
