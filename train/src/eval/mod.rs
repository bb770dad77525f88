//! Using a trained run: sampling a policy (`policy`), `serve`'s JSON-lines protocol (`protocol`),
//! the one receding-horizon loop over an environment (`env`) with the sample task's simulator
//! (`sample_task`) and gym-pusht (`pusht`, feature `pusht`) behind it, and the occluder of
//! `eval --occlude` (`occlusion`).

pub mod env;
pub mod occlusion;
pub mod policy;
pub mod protocol;
#[cfg(feature = "pusht")]
pub mod pusht;
pub mod sample_task;
