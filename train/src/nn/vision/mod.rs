//! The observation encoder of image-conditioned policies: one per camera, frames to features that
//! join the low-dim state in the U-Net's global condition, trained end to end with it. Two
//! backbones ([`EncoderKind`]): ResNet-18 with GroupNorm (diffusion_policy's, after robomimic) and a
//! small three-layer network for CPU training; both end in robomimic's spatial softmax and a
//! linear layer. Defined once as a typed tree of layers with torch names (`spec`), run on plain
//! channels-last buffers with a hand-written backward pass (`encoder`, `layers`, over `backend::im2col_2d`: 2-D
//! im2col and one product per convolution), checked against PyTorch on shared weights
//! (`tests/encoder_parity.rs`); the encoders and the U-Net as one network over one parameter vector
//! (`conditioned`). A run's camera frames and their augmentations are `training::cameras`.

mod conditioned;
mod config;
mod encoder;
mod layers;
mod spec;

#[cfg(test)]
pub(crate) use conditioned::tests as conditioned_tests;
#[cfg(test)]
pub(crate) use conditioned::tests::two_camera_net;
pub use conditioned::{CameraEncoders, EncodersTape, ImageConditionedNet, ImageInput, ImageTape};
pub use config::{CameraInput, EncoderConfig, EncoderKind, VisionSettings};
pub use encoder::{Encoder, EncoderTape};
pub use spec::{ActivationSpec, BasicBlockSpec, Conv2dSpec, ConvNormSpec, EncoderSpec, StageSpec};
