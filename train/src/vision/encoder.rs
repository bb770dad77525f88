//! The encoder for one camera on plain buffers ([`Encoder`]): frames `(B, H, W, C)` in [-1, 1] to
//! `(B, features)`, through the backbone's stages, the keypoint convolution, the spatial softmax
//! and the linear layer, with the tape its backward pass reads.

use super::config::EncoderConfig;
use super::layers::{
    BasicBlock, BasicTape, Conv2d, ConvNorm, ConvNormTape, Maps, MaxPool, SpatialSoftmax,
};
use super::spec::StageSpec;
use crate::error::{Error, Result};
use crate::net::dense::Dense;
use crate::net::on_worker;
use crate::spec::ParamLayout;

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

/// What [`Encoder::forward`] keeps for [`Encoder::backward`].
#[derive(Debug)]
pub struct EncoderTape {
    /// Each stage's input, its size and its tape, in order.
    stages: Vec<(Vec<f32>, Maps, StageTape)>,
    /// The backbone's output and size.
    backbone: (Vec<f32>, Maps),
    /// The keypoint maps' size, the softmax's attention and the keypoints.
    keypoint_maps: Maps,
    attention: Vec<f32>,
    points: Vec<f32>,
}

/// The image encoder's structure over a [`ParamLayout`]; the values come with each call.
#[derive(Debug, Clone)]
pub struct Encoder {
    config: EncoderConfig,
    layout: ParamLayout,
    stages: Vec<Stage>,
    keypoints: Conv2d,
    linear: Dense,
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
        Ok(Encoder {
            config: config.clone(),
            keypoints: Conv2d::new(l, &spec.keypoints)?,
            linear: Dense::new(l, &spec.linear)?,
            stages,
            layout,
        })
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
        let input = Maps {
            batch: frames.len() / frame,
            height: self.config.height,
            width: self.config.width,
            channels: self.config.channels,
        };
        Ok(on_worker(|| self.forward_on_worker(params, frames, input)))
    }

    fn forward_on_worker(&self, p: &[f32], frames: &[f32], input: Maps) -> (Vec<f32>, EncoderTape) {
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
            EncoderTape {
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
        let batch = tape.keypoint_maps.batch;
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
        let batch = tape.keypoint_maps.batch;
        let dpoints = self
            .linear
            .backward(p, &tape.points, dfeatures, batch, &mut g);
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
                &mut g,
                true,
            )
            .expect("asked for the input's gradient");
        for (i, (stage, (input, maps, stage_tape))) in
            self.stages.iter().zip(&tape.stages).enumerate().rev()
        {
            dx = match (stage, stage_tape) {
                // The first stage's input is the frames: only its parameters' gradients are needed.
                (Stage::ConvNorm(layer), StageTape::ConvNorm(t)) if i == 0 => {
                    layer.backward(p, input, t, &dx, &mut g, false);
                    break;
                }
                (Stage::ConvNorm(layer), StageTape::ConvNorm(t)) => layer
                    .backward(p, input, t, &dx, &mut g, true)
                    .expect("asked for the input's gradient"),
                (Stage::MaxPool(pool), StageTape::MaxPool(taken)) => {
                    pool.backward(taken, *maps, &dx)
                }
                (Stage::Basic(block), StageTape::Basic(t)) => {
                    block.backward(p, input, t, &dx, &mut g)
                }
                _ => unreachable!("every stage's tape is made by that stage"),
            };
        }
        g
    }
}
