//! Training chunks: diffusion_policy windows, action representations, normalization, the chunk table.

pub mod action;
pub mod build;
pub mod normalize;
pub mod sampler;
pub mod stream;
pub mod table;

pub use action::ActionCodec;
pub use build::{
    absolute_actions, ChunkNormalizers, ChunkRows, ChunkSpec, ChunkStats, ChunkSummary,
    EpisodeVectors, ObsPart,
};
pub use normalize::Normalizer;
pub use sampler::{create_indices, Window};
