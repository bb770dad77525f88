//! The encoder for one camera on plain buffers ([`Encoder`]): frames `(B, H, W, C)` in [-1, 1] to
//! `(B, features)`, through the backbone's stages, the keypoint convolution, the spatial softmax
//! and the linear layer, with the tape its backward pass reads.

use super::config::EncoderConfig;
use super::layers::{
    BasicBlock, BasicTape, Conv2d, ConvNorm, ConvNormTape, Maps, MaxPool, SpatialSoftmax,
};
use super::spec::StageSpec;
use crate::error::{Error, Result};
use crate::nn::spec::ParamLayout;
use crate::nn::unet::dense::Dense;
use crate::nn::unet::on_worker;

/// A backbone stage ready to run.
#[derive(Debug, Clone)]
enum Stage {
    ConvNorm(ConvNorm),
    MaxPool(MaxPool),
    Basic(Box<BasicBlock>),
}

/// What one stage keeps for the backward pass (every stage also keeps its input).
#[derive(Debug)]
enum StageTape {
    ConvNorm(ConvNormTape),
    MaxPool(Vec<u32>),
    Basic(Box<BasicTape>),
}

/// What [`Encoder::forward`] keeps for [`Encoder::backward`]: one [`GroupTape`] per group of
/// frames.
#[derive(Debug)]
pub struct EncoderTape {
    groups: Vec<GroupTape>,
}

/// The tape of one group of frames.
#[derive(Debug)]
struct GroupTape {
    /// Each stage's input, its size and its tape, in order.
    stages: Vec<(Vec<f32>, Maps, StageTape)>,
    /// The backbone's output and size.
    backbone: (Vec<f32>, Maps),
    /// The keypoint maps' size, the softmax's attention and the keypoints.
    keypoint_maps: Maps,
    attention: Vec<f32>,
    points: Vec<f32>,
}

/// About the most values one buffer of a group's pass holds (a convolution's windows or output):
/// 16 MiB of f32. Measured with glibc's allocator, whose buffers over 32 MiB were mapped afresh
/// every step: the whole batch at once spent a third of a ResNet-18 step faulting in and zeroing
/// new pages; 16 frames of 84x84 per group, enough rows for the deepest layers' products (4 MiB
/// groups were 12 % slower).
const GROUP_VALUES: usize = 1 << 22;

/// The image encoder's structure over a [`ParamLayout`]; the values come with each call.
///
/// Frames are independent of each other (GroupNorm normalizes each frame alone), so a batch runs
/// in groups of frames ([`GROUP_VALUES`]), one after the other, the parameter gradients summed in
/// group order; the grouping depends only on the shape, so results do not depend on the thread
/// count.
#[derive(Debug, Clone)]
pub struct Encoder {
    config: EncoderConfig,
    layout: ParamLayout,
    stages: Vec<Stage>,
    keypoints: Conv2d,
    linear: Dense,
    /// Frames per group.
    group_frames: usize,
}

impl Encoder {
    /// The encoder of `config` (checked), its parameters found in the layout of
    /// [`EncoderConfig::spec`].
    pub fn new(config: &EncoderConfig) -> Result<Encoder> {
        config.validate()?;
        let spec = config.spec();
        let layout = ParamLayout::new(spec.params());
        let l = &layout;
        let stages = spec
            .stages
            .iter()
            .map(|stage| {
                Ok(match stage {
                    StageSpec::ConvNorm(layer) => Stage::ConvNorm(ConvNorm::new(l, layer)?),
                    &StageSpec::MaxPool {
                        kernel,
                        stride,
                        pad,
                    } => Stage::MaxPool(MaxPool {
                        kernel,
                        stride,
                        pad,
                    }),
                    StageSpec::Basic(block) => Stage::Basic(Box::new(BasicBlock::new(l, block)?)),
                })
            })
            .collect::<Result<Vec<Stage>>>()?;
        let mut encoder = Encoder {
            config: config.clone(),
            keypoints: Conv2d::new(l, &spec.keypoints)?,
            linear: Dense::new(l, &spec.linear)?,
            stages,
            layout,
            group_frames: 1,
        };
        encoder.group_frames = (GROUP_VALUES / encoder.largest_frame_buffer()).max(1);
        Ok(encoder)
    }

    /// The most values any buffer of one frame's pass holds.
    fn largest_frame_buffer(&self) -> usize {
        let mut maps = Maps {
            batch: 1,
            height: self.config.height,
            width: self.config.width,
            channels: self.config.channels,
        };
        let mut largest = maps.len();
        for stage in &self.stages {
            let (buffer, next) = match stage {
                Stage::ConvNorm(layer) => layer.largest_buffer(maps),
                Stage::MaxPool(pool) => {
                    let next = pool.out_maps(maps);
                    (next.len(), next)
                }
                Stage::Basic(block) => block.largest_buffer(maps),
            };
            largest = largest.max(buffer);
            maps = next;
        }
        largest.max(self.keypoints.largest_buffer(maps).0)
    }

    /// The shape it was built with.
    pub fn config(&self) -> &EncoderConfig {
        &self.config
    }

    /// Where each parameter lives in the flat vector.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// Values per frame it takes.
    pub fn frame_len(&self) -> usize {
        self.config.height * self.config.width * self.config.channels
    }

    fn check_params(&self, params: &[f32]) -> Result<()> {
        if params.len() != self.layout.total() {
            return Err(Error::Shape {
                what: format!("{} image encoder", self.config.kind.name()),
                unit: "parameter",
                got: params.len(),
                expected: self.layout.total(),
            });
        }
        Ok(())
    }

    /// The features of a batch of frames (`(B, H, W, C)` channels-last, values in [-1, 1]),
    /// `(B, features)`, with the tape for [`Encoder::backward`].
    pub fn forward(&self, params: &[f32], frames: &[f32]) -> Result<(Vec<f32>, EncoderTape)> {
        self.check_params(params)?;
        let frame = self.frame_len();
        if frames.is_empty() || !frames.len().is_multiple_of(frame) {
            return Err(Error::Shape {
                what: format!(
                    "{} image encoder ({}x{}x{} frames)",
                    self.config.kind.name(),
                    self.config.height,
                    self.config.width,
                    self.config.channels
                ),
                unit: "pixel",
                got: frames.len(),
                expected: frame * (frames.len() / frame).max(1),
            });
        }
        Ok(on_worker(|| {
            let mut features = Vec::with_capacity(frames.len() / frame * self.config.features);
            let mut groups = Vec::new();
            for group in frames.chunks(self.group_frames * frame) {
                let (f, tape) = self.forward_group(params, group);
                features.extend(f);
                groups.push(tape);
            }
            (features, EncoderTape { groups })
        }))
    }

    fn forward_group(&self, p: &[f32], frames: &[f32]) -> (Vec<f32>, GroupTape) {
        let input = Maps {
            batch: frames.len() / self.frame_len(),
            height: self.config.height,
            width: self.config.width,
            channels: self.config.channels,
        };
        let mut x = frames.to_vec();
        let mut maps = input;
        let mut tapes = Vec::with_capacity(self.stages.len());
        for stage in &self.stages {
            let (out, out_maps, tape) = match stage {
                Stage::ConvNorm(layer) => {
                    let (out, m, tape) = layer.forward(p, &x, maps);
                    (out, m, StageTape::ConvNorm(tape))
                }
                Stage::MaxPool(pool) => {
                    let (out, m, taken) = pool.forward(&x, maps);
                    (out, m, StageTape::MaxPool(taken))
                }
                Stage::Basic(block) => {
                    let (out, m, tape) = block.forward(p, &x, maps);
                    (out, m, StageTape::Basic(Box::new(tape)))
                }
            };
            tapes.push((std::mem::replace(&mut x, out), maps, tape));
            maps = out_maps;
        }
        let backbone_maps = maps;
        let cols = self.keypoints.gather(&x, backbone_maps);
        let logits = self
            .keypoints
            .forward_cols(p, cols.as_deref().unwrap_or(&x), backbone_maps);
        let keypoint_maps = self.keypoints.out_maps(backbone_maps);
        let (points, attention) = SpatialSoftmax.forward(&logits, keypoint_maps);
        let features = self.linear.forward(p, &points, input.batch);
        (
            features,
            GroupTape {
                stages: tapes,
                backbone: (x, backbone_maps),
                keypoint_maps,
                attention,
                points,
            },
        )
    }

    /// The gradient of every parameter (flat, in layout order) given the gradient of the loss
    /// with respect to the features. The frames' own gradient is not computed.
    pub fn backward(
        &self,
        params: &[f32],
        tape: &EncoderTape,
        dfeatures: &[f32],
    ) -> Result<Vec<f32>> {
        self.check_params(params)?;
        let batch: usize = tape.groups.iter().map(|g| g.keypoint_maps.batch).sum();
        let expected = batch * self.config.features;
        if dfeatures.len() != expected {
            return Err(Error::Shape {
                what: format!(
                    "{} image encoder backward ({batch} frames)",
                    self.config.kind.name()
                ),
                unit: "feature gradient",
                got: dfeatures.len(),
                expected,
            });
        }
        Ok(on_worker(|| {
            self.backward_on_worker(params, tape, dfeatures)
        }))
    }

    fn backward_on_worker(&self, p: &[f32], tape: &EncoderTape, dfeatures: &[f32]) -> Vec<f32> {
        let mut g = vec![0.0; self.layout.total()];
        let mut start = 0;
        for group in &tape.groups {
            let end = start + group.keypoint_maps.batch * self.config.features;
            self.backward_group(p, group, &dfeatures[start..end], &mut g);
            start = end;
        }
        g
    }

    /// Adds one group's parameter gradients to `g`.
    fn backward_group(&self, p: &[f32], tape: &GroupTape, dfeatures: &[f32], g: &mut [f32]) {
        let batch = tape.keypoint_maps.batch;
        let dpoints = self.linear.backward(p, &tape.points, dfeatures, batch, g);
        let dlogits =
            SpatialSoftmax.backward(&tape.attention, &tape.points, tape.keypoint_maps, &dpoints);
        let (backbone, backbone_maps) = (&tape.backbone.0, tape.backbone.1);
        let cols = self.keypoints.gather(backbone, backbone_maps);
        let mut dx = self
            .keypoints
            .backward(
                p,
                cols.as_deref().unwrap_or(backbone),
                backbone_maps,
                &dlogits,
                g,
                true,
            )
            .expect("asked for the input's gradient");
        for (i, (stage, (input, maps, stage_tape))) in
            self.stages.iter().zip(&tape.stages).enumerate().rev()
        {
            dx = match (stage, stage_tape) {
                // The first stage's input is the frames: only its parameters' gradients are needed.
                (Stage::ConvNorm(layer), StageTape::ConvNorm(t)) if i == 0 => {
                    layer.backward(p, input, t, &dx, g, false);
                    break;
                }
                (Stage::ConvNorm(layer), StageTape::ConvNorm(t)) => layer
                    .backward(p, input, t, &dx, g, true)
                    .expect("asked for the input's gradient"),
                (Stage::MaxPool(pool), StageTape::MaxPool(taken)) => {
                    pool.backward(taken, *maps, &dx)
                }
                (Stage::Basic(block), StageTape::Basic(t)) => {
                    // A stage's output is the next stage's input (or the backbone's output).
                    let output = tape.stages.get(i + 1).map_or(backbone, |next| &next.0);
                    block.backward(p, (input, output), t, &dx, g)
                }
                _ => unreachable!("every stage's tape is made by that stage"),
            };
        }
    }
}
