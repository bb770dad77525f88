//! Layer 0 of dpdata: small utilities any crate may use, depending on no dpdata crate.
//! Holds the seeded rng, planar rigid poses, torchvision's random erasing with the one `KEY=VALUE`
//! parser, and (feature `python`) which interpreter an embedded Python uses.

pub mod key_value;
pub mod planar;
#[cfg(feature = "python")]
pub mod python;
pub mod random_erasing;
pub mod rng;
