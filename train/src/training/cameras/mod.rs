//! A training run's cameras: the dataset's frames decoded once and a step's batch cut from them
//! (`frames`), with the loader's crop, colour jitter and random erasing (`augment`), and the
//! cameras' encoders' shapes and each step's prepared frames (`loader`).

mod augment;
mod frames;
mod loader;

pub use augment::{frame_rng, Augmentation, ColorJitter, FrameAugment};
pub use frames::{batch_frames, CameraFrames};
pub(crate) use loader::CameraLoader;
