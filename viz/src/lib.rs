//! dpdata viz: Rerun recordings of demonstrations (`demos`), of how the demonstrations cover the task
//! (`coverage`) and of the modes of a trained policy's sampled actions (`modes`), saved as `.rrd` or
//! sent to a viewer. Entity paths follow ARCHITECTURE.md; every recording carries a blueprint.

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
