//! Training: seeded chunk batches (`data`) and a run's cameras (`cameras`), the instruction of
//! each chunk row (`instruction`), the network a run trains whichever inputs it has (`model`),
//! the DDPM schedule (`schedule`), the DDPM and CIDM objectives (`objective`), AdamW + EMA
//! (`optim`) and each preset's defaults for them (`recipe`), a batch's data-parallel shards (`shards`), the loop (`trainer`) and the run folder
//! with its checkpoints and settings (`run`).

pub mod cameras;
pub mod data;
pub mod instruction;
pub(crate) mod model;
pub mod objective;
pub mod optim;
pub mod recipe;
pub mod run;
pub mod schedule;
pub(crate) mod shards;
pub mod trainer;
