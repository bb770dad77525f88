//! Turns the `[features]` of a config into a plan over a source's arrays, and applies it per episode.

use std::borrow::Cow;
use std::path::Path;

use dpdata_media::images::{decode, Frame, FrameFormat};
use dpdata_schemas::config::{ArraySlice, Config, FeatureConfig, FeatureSource};
use dpdata_schemas::{Column, FeatureShape, FeatureSpec};

use crate::{Error, Result};

/// One array (or column) a source offers: its name and the shape of one row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceArray {
    /// Name (`state`, `observation.state`, ...).
    pub name: String,
    /// Shape of one frame.
    pub row_shape: Vec<usize>,
}

impl SourceArray {
    /// Values per frame.
    pub fn width(&self) -> usize {
        self.row_shape.iter().product()
    }

    /// Whether one frame is an `[H, W, C]` image with 1, 3 or 4 channels.
    pub fn is_image(&self) -> bool {
        matches!(self.row_shape.as_slice(), [_, _, 1 | 3 | 4])
    }
}

/// How one output feature is assembled.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedFeature {
    /// The output spec.
    pub spec: FeatureSpec,
    /// Source arrays with the dims taken from each, in concatenation order (one array for images).
    pub parts: Vec<(String, Vec<usize>)>,
    /// How an image feature's frames are stored.
    pub format: FrameFormat,
}

/// One episode's data of one source array, as the source delivers it.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceColumn {
    /// Row-major f32 values, `frames * width`.
    Values(Vec<f32>),
    /// Row-major 8-bit values, `frames * width` (a zarr `uint8` array: camera frames stay a quarter
    /// of their f32 size).
    Pixels(Vec<u8>),
    /// Encoded frames (PNG or JPEG bytes), one per frame.
    Encoded(Vec<Vec<u8>>),
}

impl SourceColumn {
    /// Rows `rows` of a column holding `total` rows.
    pub fn rows(&self, rows: std::ops::Range<usize>, total: usize) -> SourceColumn {
        match self {
            SourceColumn::Values(values) => SourceColumn::Values(row_slice(values, rows, total)),
            SourceColumn::Pixels(values) => SourceColumn::Pixels(row_slice(values, rows, total)),
            SourceColumn::Encoded(frames) => SourceColumn::Encoded(frames[rows].to_vec()),
        }
    }
}

/// Rows `rows` of row-major `values` holding `total` rows.
fn row_slice<T: Clone>(values: &[T], rows: std::ops::Range<usize>, total: usize) -> Vec<T> {
    let width = values.len() / total.max(1);
    values[rows.start * width..rows.end * width].to_vec()
}

/// Plans the features of `config` over `arrays`; with no `[features]`, every array passes through.
pub fn plan(config: &Config, arrays: &[SourceArray], input: &Path) -> Result<Vec<PlannedFeature>> {
    if config.features.is_empty() {
        return Ok(arrays.iter().map(pass_through).collect());
    }
    config
        .features
        .iter()
        .map(|(name, feature)| match &feature.source {
            FeatureSource::Arrays(slices) => plan_feature(name, slices, feature, arrays, input),
            FeatureSource::Topics(_) | FeatureSource::Camera { .. } => Err(Error::input(
                input,
                format!(
                    "features.\"{name}\" reads topic `{}`, but this input has arrays, not topics (map it with `array = ...`)",
                    feature.source.topics().join("`, `")
                ),
            )),
            FeatureSource::Derived { .. } => Err(Error::input(
                input,
                format!("features.\"{name}\" is derived (`from`), which only log inputs support; this input has arrays (map it with `array = ...`)"),
            )),
        })
        .collect()
}

fn pass_through(array: &SourceArray) -> PlannedFeature {
    let spec = match array.row_shape.as_slice() {
        [h, w, c] if array.is_image() => {
            FeatureSpec::image(&array.name, *h as u32, *w as u32, *c as u32)
        }
        _ => FeatureSpec::vector(&array.name, array.width(), None),
    };
    PlannedFeature {
        spec,
        parts: vec![(array.name.clone(), (0..array.width()).collect())],
        format: FrameFormat::Png,
    }
}

fn plan_feature(
    name: &str,
    sources: &[ArraySlice],
    feature: &FeatureConfig,
    arrays: &[SourceArray],
    input: &Path,
) -> Result<PlannedFeature> {
    let key = format!("features.\"{name}\"");
    let names = feature.names.clone();
    let mut parts = Vec::new();
    for source in sources {
        let wanted = &source.array;
        let array = arrays.iter().find(|a| &a.name == wanted).ok_or_else(|| {
            let known: Vec<&str> = arrays.iter().map(|a| a.name.as_str()).collect();
            Error::input(
                input,
                format!("{key}: array `{wanted}` does not exist; the input has {known:?}"),
            )
        })?;
        if array.is_image() && source.dims.is_none() {
            if sources.len() != 1 {
                return Err(Error::input(
                    input,
                    format!(
                        "{key}: image array `{}` cannot be concatenated with others",
                        array.name
                    ),
                ));
            }
            let [h, w, c] = array.row_shape[..] else {
                unreachable!("is_image checks three dims")
            };
            let spec = FeatureSpec::image(name, h as u32, w as u32, c as u32);
            return Ok(PlannedFeature {
                spec,
                parts: vec![(array.name.clone(), Vec::new())],
                format: feature.image_format,
            });
        }
        if feature.image_format != FrameFormat::Png {
            return Err(Error::input(
                input,
                format!(
                    "{key}.image_format: array `{}` is not an image (rows of {:?})",
                    array.name, array.row_shape
                ),
            ));
        }
        let width = array.width();
        let dims = source.dims.clone().unwrap_or_else(|| (0..width).collect());
        if let Some(bad) = dims.iter().find(|d| **d >= width) {
            return Err(Error::input(
                input,
                format!("{key}: dim {bad} of array `{}` is out of range (it has {width} values per frame)", array.name),
            ));
        }
        parts.push((array.name.clone(), dims));
    }
    let dim = parts.iter().map(|(_, d)| d.len()).sum();
    if let Some(names) = &names {
        if names.len() != dim {
            return Err(Error::input(
                input,
                format!("{key}.names has {} names for {dim} dims", names.len()),
            ));
        }
    }
    Ok(PlannedFeature {
        spec: FeatureSpec::vector(name, dim, names),
        parts,
        format: FrameFormat::Png,
    })
}

impl PlannedFeature {
    /// One raw frame of `(width, height, channels)` stored in this feature's format.
    fn store_pixels(
        &self,
        pixels: Vec<u8>,
        shape: (u32, u32, u32),
    ) -> dpdata_media::Result<Vec<u8>> {
        let (width, height, channels) = shape;
        self.format.store(None, shape, || {
            Ok(Frame {
                width,
                height,
                channels,
                pixels,
            })
        })
    }

    /// Builds this feature's column for an episode of `frames` frames from its source columns.
    pub fn build<'a>(
        &self,
        frames: usize,
        columns: &[&'a SourceColumn],
        context: &str,
    ) -> Result<Column> {
        match &self.spec.shape {
            FeatureShape::Image {
                height,
                width,
                channels,
            } => match columns.first() {
                Some(SourceColumn::Encoded(encoded)) => encoded
                    .iter()
                    .enumerate()
                    .map(|(i, bytes)| {
                        self.format
                            .store(Some(bytes), (*width, *height, *channels), || {
                                decode(bytes, &format!("{context}, `{}` frame {i}", self.spec.name))
                            })
                    })
                    .collect::<dpdata_media::Result<Vec<_>>>()
                    .map(Column::Image)
                    .map_err(Error::from),
                Some(SourceColumn::Pixels(pixels)) => {
                    let size = (*height * *width * *channels) as usize;
                    let encoded = pixels
                        .chunks_exact(size)
                        .map(|frame| {
                            self.store_pixels(frame.to_vec(), (*width, *height, *channels))
                        })
                        .collect::<dpdata_media::Result<Vec<_>>>()?;
                    Ok(Column::Image(encoded))
                }
                Some(SourceColumn::Values(values)) => {
                    let size = (*height * *width * *channels) as usize;
                    let encoded = values
                        .chunks_exact(size)
                        .map(|frame| {
                            let pixels: Vec<u8> = frame
                                .iter()
                                .map(|v| v.round().clamp(0.0, 255.0) as u8)
                                .collect();
                            self.store_pixels(pixels, (*width, *height, *channels))
                        })
                        .collect::<dpdata_media::Result<Vec<_>>>()?;
                    Ok(Column::Image(encoded))
                }
                None => Err(Error::input(
                    context,
                    format!("no source column for `{}`", self.spec.name),
                )),
            },
            FeatureShape::Vector { dim } => {
                let mut out = Vec::with_capacity(frames * dim);
                let values = |column: &'a SourceColumn| -> Option<Cow<'a, [f32]>> {
                    match column {
                        SourceColumn::Values(v) => Some(Cow::Borrowed(v.as_slice())),
                        SourceColumn::Pixels(v) => Some(v.iter().map(|p| f32::from(*p)).collect()),
                        SourceColumn::Encoded(_) => None,
                    }
                };
                // Each source as (its values, values per frame, the dims taken).
                let sources = self
                    .parts
                    .iter()
                    .zip(columns)
                    .map(|((array, dims), column)| {
                        let values = values(column).ok_or_else(|| {
                            Error::input(
                                context,
                                format!("array `{array}` is an image, not a vector"),
                            )
                        })?;
                        let width = values.len().checked_div(frames).unwrap_or(0);
                        Ok((values, width, dims.as_slice()))
                    })
                    .collect::<Result<Vec<_>>>()?;
                for frame in 0..frames {
                    for (values, width, dims) in &sources {
                        let row = &values[frame * width..(frame + 1) * width];
                        out.extend(dims.iter().map(|d| row[*d]));
                    }
                }
                Ok(Column::Vector(out))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arrays() -> Vec<SourceArray> {
        vec![
            SourceArray {
                name: "keypoint".into(),
                row_shape: vec![9, 2],
            },
            SourceArray {
                name: "state".into(),
                row_shape: vec![5],
            },
            SourceArray {
                name: "img".into(),
                row_shape: vec![4, 4, 3],
            },
        ]
    }

    #[test]
    fn pusht_mapping_concatenates_in_order() {
        let config = Config::parse(
            "[features.\"observation.state\"]\nsources = [{ array = \"keypoint\" }, { array = \"state\", dims = [0, 1] }]\n[features.\"observation.image\"]\narray = \"img\"\n",
        )
        .expect("config");
        let planned = plan(&config, &arrays(), Path::new("x.zarr")).expect("plan");
        let image = planned
            .iter()
            .find(|p| p.spec.name == "observation.image")
            .expect("image");
        assert_eq!(
            image.spec.shape,
            FeatureShape::Image {
                height: 4,
                width: 4,
                channels: 3
            }
        );
        let state = planned
            .iter()
            .find(|p| p.spec.name == "observation.state")
            .expect("state");
        assert_eq!(state.spec.vector_dim(), Some(20));
        let keypoints = SourceColumn::Values((0..36).map(|v| v as f32).collect());
        let states = SourceColumn::Values((100..110).map(|v| v as f32).collect());
        let Column::Vector(values) = state
            .build(2, &[&keypoints, &states], "test")
            .expect("build")
        else {
            panic!("vector")
        };
        assert_eq!(values.len(), 40);
        assert_eq!(&values[17..20], &[17.0, 100.0, 101.0]);
        assert_eq!(&values[37..40], &[35.0, 105.0, 106.0]);
    }

    #[test]
    fn missing_arrays_and_dims_are_named() {
        let config = Config::parse("[features.action]\narray = \"act\"\n").expect("config");
        let err = plan(&config, &arrays(), Path::new("x.zarr"))
            .expect_err("missing")
            .to_string();
        assert!(
            err.contains("x.zarr") && err.contains("`act`") && err.contains("features.\"action\""),
            "{err}"
        );
        let config =
            Config::parse("[features.action]\narray = \"state\"\ndims = [7]\n").expect("config");
        let err = plan(&config, &arrays(), Path::new("x.zarr"))
            .expect_err("dim")
            .to_string();
        assert!(err.contains("dim 7"), "{err}");
    }
}
