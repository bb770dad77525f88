//! The in-memory model of a dataset being written: feature specs and whole episodes.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The shape of a feature.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FeatureShape {
    /// A float32 vector per frame (written as a plain scalar when `dim` is 1).
    Vector {
        /// Number of values per frame.
        dim: usize,
    },
    /// An image per frame, stored as PNG.
    Image {
        /// Rows.
        height: u32,
        /// Columns.
        width: u32,
        /// 1 (gray), 3 (RGB) or 4 (RGBA).
        channels: u32,
    },
}

/// One feature of the dataset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FeatureSpec {
    /// The LeRobot key, for example `observation.state`.
    pub name: String,
    /// Its shape.
    pub shape: FeatureShape,
    /// Per-dim names, when known.
    pub names: Option<Vec<String>>,
}

impl FeatureSpec {
    /// A vector feature.
    pub fn vector(name: impl Into<String>, dim: usize, names: Option<Vec<String>>) -> Self {
        FeatureSpec {
            name: name.into(),
            shape: FeatureShape::Vector { dim },
            names,
        }
    }

    /// An image feature.
    pub fn image(name: impl Into<String>, height: u32, width: u32, channels: u32) -> Self {
        FeatureSpec {
            name: name.into(),
            shape: FeatureShape::Image {
                height,
                width,
                channels,
            },
            names: None,
        }
    }

    /// The vector width, or `None` for an image.
    pub fn vector_dim(&self) -> Option<usize> {
        match self.shape {
            FeatureShape::Vector { dim } => Some(dim),
            FeatureShape::Image { .. } => None,
        }
    }
}

/// Everything about a dataset that is not per episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSpec {
    /// Frames per second.
    pub fps: u32,
    /// `robot_type` in `meta/info.json`.
    pub robot_type: Option<String>,
    /// Features in column order.
    pub features: Vec<FeatureSpec>,
}

impl DatasetSpec {
    /// A spec of `features` at `fps`, with no robot type.
    pub fn new(fps: u32, features: Vec<FeatureSpec>) -> DatasetSpec {
        DatasetSpec {
            fps,
            robot_type: None,
            features,
        }
    }

    /// The position of a feature by name.
    pub fn feature_index(&self, name: &str) -> Option<usize> {
        self.features.iter().position(|f| f.name == name)
    }
}

/// The frames of one feature over one episode.
#[derive(Debug, Clone, PartialEq)]
pub enum Column {
    /// Row-major values, `length * dim`.
    Vector(Vec<f32>),
    /// PNG bytes per frame.
    Image(Vec<Vec<u8>>),
}

/// Where an episode came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeOrigin {
    /// Index into the manifest's inputs.
    pub input: usize,
    /// The episode's index in that input.
    pub source_episode: usize,
    /// First source frame (row) of the episode, inclusive.
    pub from_frame: usize,
    /// End source frame, exclusive.
    pub to_frame: usize,
}

/// One whole episode, columns parallel to [`DatasetSpec::features`].
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The task string.
    pub task: String,
    /// Number of frames.
    pub length: usize,
    /// One column per feature.
    pub columns: Vec<Column>,
    /// Where it came from.
    pub origin: EpisodeOrigin,
}

impl Episode {
    /// Checks every column against the spec: widths, lengths, kinds, finite values.
    pub fn validate(&self, spec: &DatasetSpec, context: &str) -> Result<()> {
        self.validate_apart(spec, context, &[])
    }

    /// [`Episode::validate`], but the image features at `apart` keep their frames elsewhere (a
    /// spill file): their columns are empty placeholders, and their lengths the caller's to check.
    pub(crate) fn validate_apart(
        &self,
        spec: &DatasetSpec,
        context: &str,
        apart: &[usize],
    ) -> Result<()> {
        if self.columns.len() != spec.features.len() {
            return Err(Error::invalid(
                context,
                format!(
                    "{} columns for {} features",
                    self.columns.len(),
                    spec.features.len()
                ),
            ));
        }
        for (index, (feature, column)) in spec.features.iter().zip(&self.columns).enumerate() {
            let ok = match (&feature.shape, column) {
                (FeatureShape::Vector { dim }, Column::Vector(v)) => v.len() == dim * self.length,
                (FeatureShape::Image { .. }, Column::Image(frames)) if apart.contains(&index) => {
                    frames.is_empty()
                }
                (FeatureShape::Image { .. }, Column::Image(frames)) => frames.len() == self.length,
                _ => false,
            };
            if !ok {
                return Err(Error::invalid(
                    format!("{context}, feature `{}`", feature.name),
                    format!(
                        "column does not hold {} frames of shape {:?}",
                        self.length, feature.shape
                    ),
                ));
            }
            if let (FeatureShape::Vector { dim }, Column::Vector(values)) = (&feature.shape, column)
            {
                if let Some(i) = values.iter().position(|x| !x.is_finite()) {
                    return Err(Error::invalid(
                        format!("{context}, feature `{}`", feature.name),
                        format!(
                            "frame {} dim {} is {}, not a finite number",
                            i / dim,
                            i % dim,
                            values[i]
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The vector column of feature `index`, if it is one.
    pub fn vector(&self, index: usize) -> Option<&[f32]> {
        match self.columns.get(index) {
            Some(Column::Vector(v)) => Some(v),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> DatasetSpec {
        DatasetSpec::new(10, vec![FeatureSpec::vector("observation.state", 2, None)])
    }

    fn episode(values: Vec<f32>) -> Episode {
        let origin = EpisodeOrigin {
            input: 0,
            source_episode: 0,
            from_frame: 0,
            to_frame: 2,
        };
        Episode {
            task: String::new(),
            length: 2,
            columns: vec![Column::Vector(values)],
            origin,
        }
    }

    #[test]
    fn widths_and_finite_values_are_checked() {
        assert!(episode(vec![0.0, 1.0, 2.0, 3.0])
            .validate(&spec(), "episode 0")
            .is_ok());
        let short = episode(vec![0.0, 1.0, 2.0])
            .validate(&spec(), "episode 0")
            .expect_err("short");
        assert!(short.to_string().contains("`observation.state`"), "{short}");
        let nan = episode(vec![0.0, 1.0, 2.0, f32::NAN])
            .validate(&spec(), "episode 0")
            .expect_err("nan");
        assert!(nan.to_string().contains("frame 1 dim 1 is NaN"), "{nan}");
    }
}
