//! Ingest sources, one module per kind (MCAP is read and inspected; its ingest is not built yet).

pub mod lerobot;
pub mod mcap;
pub mod zarr;
