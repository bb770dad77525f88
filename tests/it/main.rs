//! End-to-end tests of the `dpdata` CLI: real files in (written by independent Python writers or read
//! from the shared fixtures), datasets out, read back by the reference readers.

mod architecture;
mod augment;
mod bad_input;
mod bags;
mod check;
mod cli;
mod common;
mod confine;
mod episodes;
mod hostile;
mod language;
mod lerobot;
mod logs;
mod mcap;
mod merge;
mod modes;
mod pusht;
mod rebuild;
mod settings;
mod text;
mod train;
mod video;
mod vision;
mod viz;
mod zarr;
