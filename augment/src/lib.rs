//! Layer 3 of dpdata: new episodes from a dataset's own, each with its lineage, over layers 0-2.
//! Holds the steps behind one [`Augmentor`] trait ([`mirror`], [`erase`], [`perturb`]), the
//! [`balance`] step over behaviour modes, and the simulator replay that keeps what works ([`validate`]).
//!
//! Steps (`[[steps]]` in `augment.toml`) run in order: a geometric mirror of states, actions, images
//! and task text together, torchvision's random erasing of camera images, time-warped and jittered
//! copies; balance fills the behaviour modes a dataset lacks (mirror, perturb, duplicate) and weighs
//! its chunk rows. How the crates depend on each other and where each kind of change goes:
//! `ARCHITECTURE.md` at the repository root.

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
