//! The networks, on plain f32 buffers with hand-written backward passes over `backend`: the
//! ConditionalUnet1D defined once (`spec`) and run (`unet`, one file per layer, with the
//! attention and LayerNorm the fusion shares), bound to fixed weights for sampling (`infer`);
//! the image encoders (`vision`); the fusion of the inputs by self-attention (`fusion`);
//! safetensors in and out (`weights`).

pub mod fusion;
pub mod infer;
pub mod spec;
pub mod unet;
pub mod vision;
pub mod weights;
