//! Which dims of which feature form an episode's path (`observation.state:0,1`): drawn by `viz`
//! (two or three dims), clustered into behaviour modes by `modes` (any number).

use std::str::FromStr;

use crate::chunk::table::ChunksFile;
use crate::{DatasetSpec, Episode, Error, Result};

/// Some dims of a vector feature, in order.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PathSpec {
    /// The vector feature, for example `observation.state`.
    pub feature: String,
    /// Its dims (one at least; a drawn path takes two or three).
    pub dims: Vec<usize>,
}

impl FromStr for PathSpec {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let (feature, dims) = text.rsplit_once(':').ok_or_else(|| {
            format!("`{text}`: expected FEATURE:DIMS, for example observation.state:0,1")
        })?;
        let dims = dims
            .split(',')
            .map(|d| {
                d.trim()
                    .parse::<usize>()
                    .map_err(|_| format!("`{text}`: `{d}` is not a dim index"))
            })
            .collect::<std::result::Result<Vec<_>, _>>()?;
        Ok(PathSpec {
            feature: feature.to_string(),
            dims,
        })
    }
}

impl std::fmt::Display for PathSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> = self.dims.iter().map(usize::to_string).collect();
        write!(f, "{}:{}", self.feature, dims.join(","))
    }
}

/// A path spec resolved against a dataset: the feature's column and width.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResolvedPath {
    /// The spec.
    pub spec: PathSpec,
    /// The feature's index in the dataset spec.
    pub column: usize,
    /// The feature's width.
    pub width: usize,
}

impl PathSpec {
    /// The path a dataset suggests: the state dims its actions are relative to (`dpdata/chunks.json`),
    /// else the first two dims of `observation.state`, else of the first vector feature with two.
    pub fn default_for(spec: &DatasetSpec, chunks: Option<&ChunksFile>) -> Option<PathSpec> {
        let from_chunks = chunks.and_then(|c| {
            let dims = &c.spec.codec.state_dims;
            (2..=3).contains(&dims.len()).then(|| PathSpec {
                feature: c.spec.state_feature.clone(),
                dims: dims.clone(),
            })
        });
        let wide = |f: &&crate::FeatureSpec| f.vector_dim().is_some_and(|d| d >= 2);
        from_chunks.or_else(|| {
            spec.features
                .iter()
                .filter(wide)
                .find(|f| f.name == "observation.state")
                .or_else(|| spec.features.iter().find(wide))
                .map(|f| PathSpec {
                    feature: f.name.clone(),
                    dims: vec![0, 1],
                })
        })
    }

    /// Checks the feature and dims against the dataset.
    pub fn resolve(&self, spec: &DatasetSpec, dataset: &str) -> Result<ResolvedPath> {
        let context = format!("{dataset}: path `{self}`");
        let column = spec.feature_index(&self.feature).ok_or_else(|| {
            let vectors: Vec<&str> = spec
                .features
                .iter()
                .filter(|f| f.vector_dim().is_some())
                .map(|f| f.name.as_str())
                .collect();
            Error::invalid(
                &context,
                format!(
                    "no feature `{}` (vector features: {})",
                    self.feature,
                    vectors.join(", ")
                ),
            )
        })?;
        let width = spec.features[column]
            .vector_dim()
            .ok_or_else(|| Error::invalid(&context, "is an image feature, not a vector"))?;
        if let Some(d) = self.dims.iter().find(|d| **d >= width) {
            return Err(Error::invalid(
                &context,
                format!(
                    "dim {d} is out of range: `{}` has {width} dims",
                    self.feature
                ),
            ));
        }
        Ok(ResolvedPath {
            spec: self.clone(),
            column,
            width,
        })
    }
}

impl ResolvedPath {
    /// The path's points over an episode, one per frame.
    pub fn points(&self, episode: &Episode) -> Vec<Vec<f32>> {
        let Some(values) = episode.vector(self.column) else {
            return Vec::new();
        };
        values
            .chunks_exact(self.width)
            .map(|row| self.spec.dims.iter().map(|d| row[*d]).collect())
            .collect()
    }

    /// Whether the path is 3-D.
    pub fn is_3d(&self) -> bool {
        self.spec.dims.len() == 3
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FeatureSpec;

    fn spec() -> DatasetSpec {
        DatasetSpec::new(
            10,
            vec![
                FeatureSpec::image("observation.image", 8, 8, 3),
                FeatureSpec::vector("observation.state", 3, None),
            ],
        )
    }

    #[test]
    fn specs_parse_resolve_and_default() {
        let p: PathSpec = "observation.state:0,2".parse().expect("parse");
        assert_eq!(p.dims, vec![0, 2]);
        assert_eq!(p.to_string(), "observation.state:0,2");
        let r = p.resolve(&spec(), "d").expect("resolve");
        assert_eq!((r.column, r.width, r.is_3d()), (1, 3, false));
        assert_eq!(
            "observation.state:0".parse::<PathSpec>().map(|p| p.dims),
            Ok(vec![0])
        );
        assert!("observation.state:".parse::<PathSpec>().is_err());
        assert!("observation.state".parse::<PathSpec>().is_err());
        let far: PathSpec = "observation.state:0,3".parse().expect("parse");
        let err = far.resolve(&spec(), "d").expect_err("dim 3");
        assert!(err.to_string().contains("dim 3 is out of range"), "{err}");
        let image: PathSpec = "observation.image:0,1".parse().expect("parse");
        assert!(image.resolve(&spec(), "d").is_err());
        assert_eq!(
            PathSpec::default_for(&spec(), None),
            Some(PathSpec {
                feature: "observation.state".into(),
                dims: vec![0, 1]
            })
        );
    }
}
