//! dpdata augment: new episodes from a dataset's own, each with its lineage. Steps (`[[steps]]` in
//! `augment.toml`) run in order behind one trait ([`Augmentor`]): a geometric mirror of states,
//! actions, images and task text together ([`mirror`]), and torchvision's random erasing of camera
//! images ([`erase`]), time-warped and jittered copies ([`perturb`]); a [`balance`] step fills the
//! behaviour modes a dataset lacks (mirror, perturb, duplicate) and weighs its chunk rows. New
//! episodes can be replayed in the task's simulator and kept only when they reach their expected
//! outcome ([`validate`]).
//!
//! How the crates depend on each other and where each kind of change goes: `ARCHITECTURE.md` at
//! the repository root.

pub mod augmentor;
pub mod balance;
pub mod config;
pub mod erase;
mod error;
pub mod mirror;
pub mod perturb;
pub mod pipeline;
pub mod report;
pub mod subset;
pub mod validate;

pub use augmentor::{Augmentor, Derived};
pub use config::AugmentConfig;
pub use error::{Error, Result};
pub use pipeline::{augment, AugmentRequest, EpisodeQuery, QueryError};
pub use report::AugmentReport;
pub use validate::ValidatorKind;
