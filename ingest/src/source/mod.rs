//! Ingest sources, one module per kind: LeRobot datasets, diffusion_policy zarr buffers and MCAP files
//! (ROS bags are in `bags`).

pub mod lerobot;
pub mod mcap;
mod mcap_chunk;
mod mcap_lengths;
pub mod zarr;
