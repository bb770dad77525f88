//! `kind = "mirror"`: one reflection applied to states, actions, images and task text together.
//! Vector dims are points, directions, planar angles, quaternions, rigid bodies (keypoints recomputed
//! from the mirrored pose), sign flips or swapped blocks; every camera has an image map; task words
//! are swapped. Every episode is checked to come back from two mirrors (an involution).

pub mod geometry;
pub mod image;
pub mod rigid;

use std::collections::BTreeMap;

use dpdata_media::images::{decode, FrameFormat};
use dpdata_schemas::{Column, DatasetSpec, Episode, FeatureShape};
use serde_json::json;

use crate::augmentor::{Augmentor, Derived, Measures};
use crate::config::{AngleWrap, ImageMap, MirrorConfig, QuaternionOrder};
use crate::{Error, Result};
use geometry::{angle_difference, wrap, Reflection};
use rigid::RigidBody;

/// The largest error two mirrors may leave.
pub const INVOLUTION_TOLERANCE: f64 = 1e-9;

/// One map over some dims of a vector feature.
#[derive(Debug, Clone, PartialEq)]
enum DimMap {
    Point(Vec<usize>),
    Direction(Vec<usize>),
    Angle {
        dim: usize,
        axis: f64,
        wrap: AngleWrap,
    },
    /// Dims of x, y, z, w.
    Quaternion([usize; 4]),
    Negate(Vec<usize>),
    Rigid(RigidBody),
}

/// Everything the mirror does to one vector feature.
#[derive(Debug, Clone, PartialEq, Default)]
struct VectorMap {
    maps: Vec<DimMap>,
    swaps: Vec<(Vec<usize>, Vec<usize>)>,
    /// Dims holding angles (compared modulo 2 pi).
    angles: Vec<usize>,
}

/// The compiled mirror step.
#[derive(Debug, Clone)]
pub struct Mirror {
    step: usize,
    reflection: Reflection,
    spec: DatasetSpec,
    vectors: BTreeMap<usize, VectorMap>,
    images: BTreeMap<usize, ImageMap>,
    words: Vec<(String, String)>,
    params: serde_json::Value,
}

fn step_error(step: usize, key: impl Into<String>, message: impl Into<String>) -> Error {
    Error::Step {
        step,
        kind: "mirror",
        key: key.into(),
        message: message.into(),
    }
}

impl Mirror {
    /// Compiles the config of step `step` against the dataset's features.
    pub fn compile(step: usize, config: &MirrorConfig, spec: &DatasetSpec) -> Result<Mirror> {
        let reflection = Reflection::new(&config.plane.normal, config.plane.offset)
            .filter(|r| (2..=3).contains(&r.dim()))
            .ok_or_else(|| {
                step_error(
                    step,
                    "plane.normal",
                    format!(
                        "{:?} is not a line (2 numbers) or plane (3 numbers) normal of non-zero length",
                        config.plane.normal
                    ),
                )
            })?;
        let mut compiler = Compiler {
            step,
            spec,
            vectors: BTreeMap::new(),
            claimed: BTreeMap::new(),
        };
        let dim = reflection.dim();
        for (i, p) in config.points.iter().enumerate() {
            let key = format!("points[{i}]");
            let dims = compiler.claim(&key, &p.feature, &p.dims)?;
            if dims.len() % dim != 0 {
                return Err(step_error(step, key, format!("{} dims do not form {dim}-D points (the plane is {dim}-D): give {dim} dims per point", dims.len())));
            }
            for point in dims.chunks(dim) {
                compiler.push(&p.feature, DimMap::Point(point.to_vec()));
            }
        }
        for (i, d) in config.directions.iter().enumerate() {
            let key = format!("directions[{i}]");
            let dims = compiler.claim(&key, &d.feature, &d.dims)?;
            if dims.len() % dim != 0 {
                return Err(step_error(
                    step,
                    key,
                    format!("{} dims do not form {dim}-D directions", dims.len()),
                ));
            }
            for v in dims.chunks(dim) {
                compiler.push(&d.feature, DimMap::Direction(v.to_vec()));
            }
        }
        for (i, a) in config.angles.iter().enumerate() {
            let key = format!("angles[{i}]");
            if dim != 2 {
                return Err(step_error(step, key, "planar angles need a mirror line (a 2-number normal); use quaternions for a 3-D plane"));
            }
            compiler.claim(&key, &a.feature, &[a.dim])?;
            compiler.push(
                &a.feature,
                DimMap::Angle {
                    dim: a.dim,
                    axis: a.symmetry_axis,
                    wrap: a.wrap,
                },
            );
        }
        for (i, q) in config.quaternions.iter().enumerate() {
            let key = format!("quaternions[{i}]");
            if dim != 3 {
                return Err(step_error(
                    step,
                    key,
                    "quaternions need a mirror plane (a 3-number normal)",
                ));
            }
            let dims = compiler.claim(&key, &q.feature, &q.dims)?;
            let [a, b, c, d] = dims[..] else {
                return Err(step_error(
                    step,
                    key,
                    format!("{} dims: a quaternion has 4", dims.len()),
                ));
            };
            let xyzw = match q.order {
                QuaternionOrder::Xyzw => [a, b, c, d],
                QuaternionOrder::Wxyz => [b, c, d, a],
            };
            compiler.push(&q.feature, DimMap::Quaternion(xyzw));
        }
        for (i, n) in config.negate.iter().enumerate() {
            let dims = compiler.claim(&format!("negate[{i}]"), &n.feature, &n.dims)?;
            compiler.push(&n.feature, DimMap::Negate(dims));
        }
        for (i, r) in config.rigid_bodies.iter().enumerate() {
            let key = format!("rigid_bodies[{i}]");
            if dim != 2 {
                return Err(step_error(
                    step,
                    key,
                    "rigid bodies are planar: they need a mirror line",
                ));
            }
            let dims = compiler.claim(&key, &r.feature, &r.keypoints)?;
            if dims.len() != 2 * r.local.len() || r.local.len() < 2 {
                return Err(step_error(
                    step,
                    format!("{key}.local"),
                    format!(
                        "{} local keypoints for {} keypoint dims: give one [x, y] per keypoint (at least 2)",
                        r.local.len(),
                        dims.len()
                    ),
                ));
            }
            compiler.push(
                &r.feature,
                DimMap::Rigid(RigidBody {
                    dims,
                    local: r.local.clone(),
                    pivot: r.pivot,
                    symmetry_axis: r.symmetry_axis,
                }),
            );
        }
        for (i, s) in config.swaps.iter().enumerate() {
            let key = format!("swaps[{i}]");
            let index = compiler.vector(&key, &s.feature)?;
            let width = spec.features[index].vector_dim().unwrap_or(0);
            if s.a.len() != s.b.len() || s.a.is_empty() {
                return Err(step_error(
                    step,
                    key,
                    "blocks `a` and `b` must be non-empty and as long",
                ));
            }
            if let Some(d) = s.a.iter().chain(&s.b).find(|d| **d >= width) {
                return Err(step_error(
                    step,
                    key,
                    format!("dim {d} is past the end of `{}` ({width} dims)", s.feature),
                ));
            }
            if s.a.iter().any(|d| s.b.contains(d)) {
                return Err(step_error(step, key, "blocks `a` and `b` overlap"));
            }
            compiler
                .vectors
                .entry(index)
                .or_default()
                .swaps
                .push((s.a.clone(), s.b.clone()));
        }
        let mut images = BTreeMap::new();
        for (name, map) in &config.images {
            let key = format!("images.\"{name}\"");
            let Some(index) = spec.feature_index(name) else {
                return Err(step_error(
                    step,
                    key,
                    format!(
                        "the dataset has no feature `{name}` (its images: {})",
                        image_names(spec)
                    ),
                ));
            };
            let FeatureShape::Image { height, width, .. } = spec.features[index].shape else {
                return Err(step_error(
                    step,
                    key,
                    format!("`{name}` is a vector feature, not a camera"),
                ));
            };
            if image::needs_square(*map) && height != width {
                return Err(step_error(step, key, format!("{map:?} needs a square image; `{name}` is {height}x{width}: use flip_h or flip_v")));
            }
            images.insert(index, *map);
        }
        for (index, feature) in spec.features.iter().enumerate() {
            if matches!(feature.shape, FeatureShape::Image { .. }) && !images.contains_key(&index) {
                return Err(step_error(
                    step,
                    format!("images.\"{}\"", feature.name),
                    "this camera has no map: add `flip_h`, `flip_v`, `transpose` or `anti_transpose` for it (a mirrored scene needs every image mirrored with it)",
                ));
            }
        }
        for map in compiler.vectors.values_mut() {
            let angles: Vec<usize> = map
                .maps
                .iter()
                .filter_map(|m| match m {
                    DimMap::Angle { dim, .. } => Some(*dim),
                    _ => None,
                })
                .collect();
            map.angles = angles;
        }
        Ok(Mirror {
            step,
            reflection,
            spec: spec.clone(),
            vectors: compiler.vectors,
            images,
            words: config
                .words
                .iter()
                .map(|(a, b)| (a.clone(), b.clone()))
                .collect(),
            params: serde_json::to_value(config).unwrap_or_default(),
        })
    }

    /// One frame of a vector feature, mirrored (f64 throughout).
    fn mirror_row(&self, map: &VectorMap, row: &[f64]) -> Vec<f64> {
        let mut out = row.to_vec();
        for m in &map.maps {
            match m {
                DimMap::Point(dims) | DimMap::Direction(dims) => {
                    let x: Vec<f64> = dims.iter().map(|d| row[*d]).collect();
                    let y = if matches!(m, DimMap::Point(_)) {
                        self.reflection.point(&x)
                    } else {
                        self.reflection.direction(&x)
                    };
                    for (d, v) in dims.iter().zip(y) {
                        out[*d] = v;
                    }
                }
                DimMap::Angle { dim, axis, wrap: w } => {
                    out[*dim] = wrap(self.reflection.angle(row[*dim], *axis), *w);
                }
                DimMap::Quaternion([x, y, z, w]) => {
                    let (w2, v) = self
                        .reflection
                        .quaternion(row[*w], [row[*x], row[*y], row[*z]]);
                    (out[*x], out[*y], out[*z], out[*w]) = (v[0], v[1], v[2], w2);
                }
                DimMap::Negate(dims) => {
                    for d in dims {
                        out[*d] = -row[*d];
                    }
                }
                DimMap::Rigid(body) => {
                    let (pose, _) = body.fit(row);
                    body.write(body.mirror_pose(pose, &self.reflection), &mut out);
                }
            }
        }
        for (a, b) in &map.swaps {
            for (i, j) in a.iter().zip(b) {
                out.swap(*i, *j);
            }
        }
        out
    }

    /// What two mirrors must give back: the row with each rigid body's keypoints on its fitted pose;
    /// and the largest fit residual.
    fn expected_after_two(&self, map: &VectorMap, row: &[f64]) -> (Vec<f64>, f64) {
        let mut out = row.to_vec();
        let mut residual: f64 = 0.0;
        for m in &map.maps {
            if let DimMap::Rigid(body) = m {
                let (pose, r) = body.fit(row);
                residual = residual.max(r);
                body.write(pose, &mut out);
            }
        }
        (out, residual)
    }

    fn mirror_vector(
        &self,
        map: &VectorMap,
        values: &[f32],
        dim: usize,
    ) -> (Vec<f32>, f64, Option<f64>) {
        let mut out = Vec::with_capacity(values.len());
        let (mut error, mut residual): (f64, f64) = (0.0, 0.0);
        let rigid = map.maps.iter().any(|m| matches!(m, DimMap::Rigid(_)));
        for frame in values.chunks_exact(dim) {
            let row: Vec<f64> = frame.iter().map(|v| f64::from(*v)).collect();
            let once = self.mirror_row(map, &row);
            let twice = self.mirror_row(map, &once);
            let (expected, r) = self.expected_after_two(map, &row);
            residual = residual.max(r);
            for (d, (a, b)) in twice.iter().zip(&expected).enumerate() {
                let e = if map.angles.contains(&d) {
                    angle_difference(*a, *b).abs()
                } else {
                    (a - b).abs()
                };
                error = error.max(e);
            }
            out.extend(once.iter().map(|v| *v as f32));
        }
        (out, error, rigid.then_some(residual))
    }

    fn mirror_images(
        &self,
        frames: &[Vec<u8>],
        map: ImageMap,
        context: &str,
    ) -> Result<(Vec<Vec<u8>>, bool)> {
        let mut involution = true;
        let frames = frames
            .iter()
            .enumerate()
            .map(|(i, bytes)| {
                let frame = decode(bytes, &format!("{context}, frame {i}"))?;
                let (h, w, c) = (
                    frame.height as usize,
                    frame.width as usize,
                    frame.channels as usize,
                );
                let mirrored = image::mirror(&frame.pixels, h, w, c, map);
                if i == 0 {
                    involution = image::mirror(&mirrored, h, w, c, map) == frame.pixels;
                }
                Ok(FrameFormat::encode_like(
                    bytes,
                    &mirrored,
                    (frame.width, frame.height, frame.channels),
                )?)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((frames, involution))
    }

    /// The task text with the configured words swapped (whole words; a capital first letter or an
    /// all-capital word keeps its case).
    pub fn swap_words(&self, text: &str) -> String {
        let mut out = String::with_capacity(text.len());
        let mut word = String::new();
        let flush = |word: &mut String, out: &mut String| {
            out.push_str(&self.swapped(word));
            word.clear();
        };
        for ch in text.chars() {
            if ch.is_alphanumeric() || ch == '_' {
                word.push(ch);
            } else {
                flush(&mut word, &mut out);
                out.push(ch);
            }
        }
        flush(&mut word, &mut out);
        out
    }

    fn swapped(&self, word: &str) -> String {
        let lower = word.to_lowercase();
        let other = self.words.iter().find_map(|(a, b)| {
            if a.to_lowercase() == lower {
                Some(b)
            } else if b.to_lowercase() == lower {
                Some(a)
            } else {
                None
            }
        });
        let Some(other) = other else {
            return word.to_string();
        };
        if word.len() > 1 && word.chars().all(|c| !c.is_lowercase()) {
            other.to_uppercase()
        } else if word.chars().next().is_some_and(char::is_uppercase) {
            let mut chars = other.chars();
            chars
                .next()
                .map(|c| c.to_uppercase().chain(chars).collect())
                .unwrap_or_default()
        } else {
            other.clone()
        }
    }
}

fn image_names(spec: &DatasetSpec) -> String {
    let names: Vec<String> = spec
        .features
        .iter()
        .filter(|f| matches!(f.shape, FeatureShape::Image { .. }))
        .map(|f| format!("`{}`", f.name))
        .collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// Checks feature names and dims while the mirror is compiled; each dim may have one map.
struct Compiler<'a> {
    step: usize,
    spec: &'a DatasetSpec,
    vectors: BTreeMap<usize, VectorMap>,
    claimed: BTreeMap<(usize, usize), String>,
}

impl Compiler<'_> {
    fn vector(&self, key: &str, feature: &str) -> Result<usize> {
        let vectors: Vec<String> = self
            .spec
            .features
            .iter()
            .filter(|f| f.vector_dim().is_some())
            .map(|f| format!("`{}`", f.name))
            .collect();
        let index = self.spec.feature_index(feature).ok_or_else(|| {
            step_error(
                self.step,
                format!("{key}.feature"),
                format!(
                    "the dataset has no feature `{feature}` (its vectors: {})",
                    vectors.join(", ")
                ),
            )
        })?;
        if self.spec.features[index].vector_dim().is_none() {
            return Err(step_error(
                self.step,
                format!("{key}.feature"),
                format!("`{feature}` is an image: cameras are mirrored under `images`"),
            ));
        }
        Ok(index)
    }

    fn claim(&mut self, key: &str, feature: &str, dims: &[usize]) -> Result<Vec<usize>> {
        let index = self.vector(key, feature)?;
        let width = self.spec.features[index].vector_dim().unwrap_or(0);
        if dims.is_empty() {
            return Err(step_error(
                self.step,
                format!("{key}.dims"),
                "no dims given",
            ));
        }
        for d in dims {
            if *d >= width {
                return Err(step_error(
                    self.step,
                    format!("{key}.dims"),
                    format!(
                        "dim {d} is past the end of `{feature}` ({width} dims, 0..{})",
                        width.saturating_sub(1)
                    ),
                ));
            }
            if let Some(other) = self.claimed.insert((index, *d), key.to_string()) {
                return Err(step_error(
                    self.step,
                    format!("{key}.dims"),
                    format!("dim {d} of `{feature}` is already mapped by `{other}`: each dim has one map"),
                ));
            }
        }
        Ok(dims.to_vec())
    }

    fn push(&mut self, feature: &str, map: DimMap) {
        if let Some(index) = self.spec.feature_index(feature) {
            self.vectors.entry(index).or_default().maps.push(map);
        }
    }
}

impl Augmentor for Mirror {
    fn kind(&self) -> &'static str {
        "mirror"
    }

    fn derive(&self, parent: &Episode, parent_index: usize, _seed: u64) -> Result<Vec<Derived>> {
        let mut episode = parent.clone();
        let mut involution_error: f64 = 0.0;
        let mut residual: Option<f64> = None;
        for (index, column) in episode.columns.iter_mut().enumerate() {
            let feature = &self.spec.features[index];
            match column {
                Column::Vector(values) => {
                    let Some(map) = self.vectors.get(&index) else {
                        continue;
                    };
                    let dim = feature.vector_dim().unwrap_or(1);
                    let (mirrored, error, r) = self.mirror_vector(map, values, dim);
                    involution_error = involution_error.max(error);
                    if let Some(r) = r {
                        residual = Some(residual.unwrap_or(0.0).max(r));
                    }
                    *values = mirrored;
                }
                Column::Image(frames) => {
                    let Some(map) = self.images.get(&index) else {
                        continue;
                    };
                    let context = format!("episode {parent_index}, `{}`", feature.name);
                    let (mirrored, involution) = self.mirror_images(frames, *map, &context)?;
                    if !involution {
                        involution_error = f64::INFINITY;
                    }
                    *frames = mirrored;
                }
            }
        }
        episode.task = self.swap_words(&parent.task);
        if self.swap_words(&episode.task) != parent.task {
            involution_error = f64::INFINITY;
        }
        if involution_error > INVOLUTION_TOLERANCE {
            return Err(step_error(
                self.step,
                "plane",
                format!("episode {parent_index} does not come back from two mirrors (error {involution_error:e} > {INVOLUTION_TOLERANCE:e}): the maps are not a reflection"),
            ));
        }
        Ok(vec![Derived {
            episode,
            params: json!({ "step": self.step, "config": self.params, "involution_error": involution_error, "rigid_fit_residual": residual }),
            seed: None,
            measures: Measures {
                involution_error: Some(involution_error),
                rigid_fit_residual: residual,
                erased: Vec::new(),
            },
        }])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::AugmentConfig;
    use crate::config::StepConfig;
    use dpdata_schemas::{EpisodeOrigin, FeatureSpec};

    fn spec() -> DatasetSpec {
        DatasetSpec::new(
            10,
            vec![
                FeatureSpec::vector("observation.state", 3, None),
                FeatureSpec::vector("action", 2, None),
            ],
        )
    }

    fn mirror(text: &str) -> Result<Mirror> {
        let config = AugmentConfig::parse(text)?;
        let StepConfig::Mirror(m) = &config.steps[0] else {
            panic!("a mirror step");
        };
        Mirror::compile(0, m, &spec())
    }

    const STEP: &str = "[[steps]]\nkind = \"mirror\"\nplane = { normal = [1, 0], offset = 0.5 }\n";

    #[test]
    fn points_angles_and_words_are_mirrored_together() {
        let m = mirror(&format!("{STEP}points = [{{ feature = \"observation.state\", dims = [0, 1] }}, {{ feature = \"action\", dims = [0, 1] }}]\nangles = [{{ feature = \"observation.state\", dim = 2, wrap = \"minus_pi_to_pi\" }}]\nwords = {{ left = \"right\" }}\n")).expect("compile");
        let episode = Episode {
            task: "Go Left, not right".into(),
            length: 2,
            columns: vec![
                Column::Vector(vec![0.2, 0.3, 0.5, 0.25, 0.5, 0.0]),
                Column::Vector(vec![0.1, 0.9, 0.75, 0.5]),
            ],
            origin: EpisodeOrigin {
                input: 0,
                source_episode: 0,
                from_frame: 0,
                to_frame: 2,
            },
        };
        let derived = m.derive(&episode, 0, 0).expect("derive");
        let out = &derived[0].episode;
        assert_eq!(out.task, "Go Right, not left");
        let Column::Vector(state) = &out.columns[0] else {
            panic!("vector");
        };
        assert!((state[0] - 0.8).abs() < 1e-6 && (state[1] - 0.3).abs() < 1e-6);
        assert!((state[2] - (std::f32::consts::PI - 0.5)).abs() < 1e-6);
        assert!(derived[0].measures.involution_error.expect("measured") < 1e-12);
    }

    #[test]
    fn bad_maps_are_refused_with_the_key() {
        let missing = mirror(&format!(
            "{STEP}points = [{{ feature = \"observation.pose\", dims = [0, 1] }}]\n"
        ))
        .expect_err("missing");
        let text = missing.to_string();
        assert!(
            text.contains("steps[0] (mirror), key `points[0].feature`"),
            "{text}"
        );
        assert!(text.contains("`observation.state`"), "{text}");
        let past = mirror(&format!(
            "{STEP}points = [{{ feature = \"action\", dims = [1, 2] }}]\n"
        ))
        .expect_err("dim");
        assert!(
            past.to_string()
                .contains("dim 2 is past the end of `action`"),
            "{past}"
        );
        let twice = mirror(&format!("{STEP}points = [{{ feature = \"action\", dims = [0, 1] }}]\nnegate = [{{ feature = \"action\", dims = [1] }}]\n")).expect_err("twice");
        assert!(
            twice.to_string().contains("already mapped by `points[0]`"),
            "{twice}"
        );
        let odd = mirror(&format!(
            "{STEP}points = [{{ feature = \"observation.state\", dims = [0, 1, 2] }}]\n"
        ))
        .expect_err("odd");
        assert!(odd.to_string().contains("do not form 2-D points"), "{odd}");
        let quaternion = mirror(&format!(
            "{STEP}quaternions = [{{ feature = \"observation.state\", dims = [0, 1, 2] }}]\n"
        ))
        .expect_err("quaternion");
        assert!(
            quaternion.to_string().contains("need a mirror plane"),
            "{quaternion}"
        );
    }

    #[test]
    fn quaternions_swaps_and_signs_undo_themselves() {
        let spec = DatasetSpec::new(10, vec![FeatureSpec::vector("observation.state", 9, None)]);
        let config = AugmentConfig::parse("[[steps]]\nkind = \"mirror\"\nplane = { normal = [0, 1, 0] }\npoints = [{ feature = \"observation.state\", dims = [0, 1, 2] }]\nquaternions = [{ feature = \"observation.state\", dims = [3, 4, 5, 6] }]\nnegate = [{ feature = \"observation.state\", dims = [7] }]\nswaps = [{ feature = \"observation.state\", a = [7], b = [8] }]\n").expect("parse");
        let StepConfig::Mirror(m) = &config.steps[0] else {
            panic!("mirror");
        };
        let m = Mirror::compile(0, m, &spec).expect("compile");
        let map = &m.vectors[&0];
        let row = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.927, 0.5, -0.25];
        let once = m.mirror_row(map, &row);
        assert_eq!(
            once,
            vec![1.0, -2.0, 3.0, -0.1, 0.2, -0.3, 0.927, -0.25, -0.5]
        );
        // A sign flip on one arm only, then the swap, is no reflection: two mirrors do not undo it.
        let episode = Episode {
            task: String::new(),
            length: 1,
            columns: vec![Column::Vector(row.iter().map(|v| *v as f32).collect())],
            origin: EpisodeOrigin {
                input: 0,
                source_episode: 0,
                from_frame: 0,
                to_frame: 1,
            },
        };
        let err = m.derive(&episode, 4, 0).expect_err("not an involution");
        assert!(
            err.to_string()
                .contains("episode 4 does not come back from two mirrors"),
            "{err}"
        );
    }
}
