//! Layer 1 of dpdata: the simulated tasks, over `dpdata-core` only.
//! Holds the bimodal sample task (its simulator, vision and language variants, instructions) and
//! Push-T's keypoint layout with the one gym-pusht bridge (`python/pusht.py`, feature `python`).

pub mod pusht;
pub mod sample_task;
