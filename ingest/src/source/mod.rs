//! Ingest sources, one module per kind.

pub mod lerobot;
pub mod zarr;
