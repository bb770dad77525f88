//! Using a trained run: sampling a policy (`policy`), `serve`'s JSON-lines protocol (`protocol`),
//! closed-loop rollouts in the sample task (`rollout`) and in gym-pusht (`pusht_env`, feature
//! `pusht`), and the occluder of `eval --occlude` (`occlusion`).

pub mod occlusion;
pub mod policy;
pub mod protocol;
#[cfg(feature = "pusht")]
pub mod pusht_env;
pub mod rollout;
