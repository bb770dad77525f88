//! Layer 4 of dpdata: the jobs over whole datasets that take more than one middle crate, which the
//! binary calls. Holds the incremental rebuild (`rebuild`: ingest, merge, augment, commit), the
//! episode table and its SQL selection (`episode_table`), and the requests both make (`requests`).

pub mod episode_table;
pub mod rebuild;
pub mod requests;
