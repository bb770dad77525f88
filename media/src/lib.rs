//! Layer 0 of dpdata: frames and videos, depending on no dpdata crate.
//! Holds the PNG/JPEG frame codec (`images`) and video (`video`: AV1 decoded in the process by
//! libdav1d, everything else and encoding through FFmpeg's binaries), with
//! the one error type both return; the dataset format (`dpdata-schemas`) stores what they read.

mod error;
pub mod images;
mod turbojpeg;
pub mod video;

pub use error::{Error, Result};
