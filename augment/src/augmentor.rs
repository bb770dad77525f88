//! The one trait every augmentor implements, and the seeds its draws use.

use dpdata_core::rng::Rng;
use dpdata_schemas::Episode;

use crate::Result;

/// A new episode made from a parent.
#[derive(Debug, Clone, PartialEq)]
pub struct Derived {
    /// The episode (its origin is the parent's).
    pub episode: Episode,
    /// The parameters recorded in its lineage.
    pub params: serde_json::Value,
    /// The seed of its draws, for transforms that draw.
    pub seed: Option<u64>,
    /// What the step report sums up over its episodes.
    pub measures: Measures,
}

/// Per-episode figures a step reports.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Measures {
    /// Mirror: the largest difference between a frame and the frame mirrored twice.
    pub involution_error: Option<f64>,
    /// Mirror: the largest distance of a rigid body's keypoints from its fitted pose.
    pub rigid_fit_residual: Option<f64>,
    /// Erase: the erased share of each image, `None` for an image left as it was.
    pub erased: Vec<Option<f64>>,
}

/// A transform of episodes: a mirror, random erasing, ...
pub trait Augmentor: Sync {
    /// The step kind, as `kind = "..."` names it.
    fn kind(&self) -> &'static str;

    /// The new episodes made from `parent` (episode `parent_index` of the set the step sees), with
    /// every draw seeded from `seed`.
    fn derive(&self, parent: &Episode, parent_index: usize, seed: u64) -> Result<Vec<Derived>>;
}

/// A seed for one draw, mixed from its parts (config seed, step, episode, copy, frame, camera).
pub fn seed_of(parts: &[u64]) -> u64 {
    parts.iter().fold(0x5EED_0FD9_DA7A_0000, |acc, part| {
        Rng::new(acc ^ part.wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_depend_on_every_part_and_its_place() {
        let base = seed_of(&[0, 1, 2]);
        assert_eq!(base, seed_of(&[0, 1, 2]));
        assert_ne!(base, seed_of(&[0, 2, 1]));
        assert_ne!(base, seed_of(&[0, 1, 3]));
        assert_ne!(base, seed_of(&[1, 1, 2]));
    }
}
