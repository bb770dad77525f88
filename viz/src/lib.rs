//! Layer 3 of dpdata: Rerun recordings, over the dataset format and behaviour modes.
//! Holds the recordings of demonstrations (`demos`), of how they cover the task (`coverage`) and of
//! a trained policy's sampled modes (`modes`), and where they go (`sink`: `.rrd` or a viewer).
//!
//! Entity paths follow ARCHITECTURE.md; every recording carries a blueprint.

pub mod coverage;
pub mod demos;
pub mod entity;
mod error;
pub mod modes;
pub mod palette;
pub mod progress;
pub mod sink;
pub mod source;

pub use error::{Error, Result};
/// A view layout: a Rerun blueprint container.
pub use rerun::blueprint::ContainerLike as Layout;

/// Layouts as the tabs of one layout.
pub fn tabs(layouts: Vec<Layout>) -> Layout {
    rerun::blueprint::Tabs::new(layouts).into()
}
pub use dpdata_schemas::path_spec::{PathSpec, ResolvedPath};
pub use dpdata_schemas::selection::EpisodeSelection;
pub use sink::{Recording, Sink};
pub use source::VizDataset;
