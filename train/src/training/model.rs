//! The network a run trains ([`Model`]): the U-Net on the stacked low-dim state, the cameras'
//! encoders and the U-Net ([`ImageConditionedNet`]), or either with an instruction or a fusion
//! ([`FusedNet`]), behind one forward and backward pass.

use crate::error::{Error, Result};
use crate::nn::fusion::{FusedInput, FusedNet, FusedTape, TextRows};
use crate::nn::spec::ParamLayout;
use crate::nn::unet::{NetInput, Network, Tape};
use crate::nn::vision::{ImageConditionedNet, ImageInput, ImageTape};
use crate::training::run::RunFile;

/// The network of a run.
#[derive(Debug, Clone)]
pub(crate) enum Model {
    /// Conditioned on the stacked low-dim state.
    State(Network),
    /// Conditioned on camera frames and the low-dim state.
    Image(ImageConditionedNet),
    /// Conditioned on the observation and the instruction, or through a fusion.
    Fused(Box<FusedNet>),
}

/// What [`Model::forward`] keeps for [`Model::backward`].
#[derive(Debug)]
pub(crate) enum ModelTape {
    State(Tape),
    Image(ImageTape),
    Fused(FusedTape),
}

/// A model's inputs besides the noisy chunk and its step: each camera's prepared frames (none for
/// a state-only model) and each row's instruction.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Observed<'a> {
    pub frames: &'a [&'a [f32]],
    pub text: TextRows<'a>,
}

impl Model {
    /// The network `run` describes.
    pub(crate) fn for_run(run: &RunFile) -> Result<Model> {
        if let Some(net) = run.fused_network()? {
            return Ok(Model::Fused(Box::new(net)));
        }
        Ok(match run.image_network()? {
            Some(net) => Model::Image(net),
            None => Model::State(Network::new(&run.model)?),
        })
    }

    /// Where each parameter lives in the flat vector.
    pub(crate) fn layout(&self) -> &ParamLayout {
        match self {
            Model::State(net) => net.layout(),
            Model::Image(net) => net.layout(),
            Model::Fused(net) => net.layout(),
        }
    }

    /// The prediction for `input`, whose `global_cond` is the stacked normalized low-dim state,
    /// and `observed`.
    pub(crate) fn forward(
        &self,
        params: &[f32],
        input: &NetInput,
        observed: Observed,
    ) -> Result<(Vec<f32>, ModelTape)> {
        if !matches!(self, Model::Fused(_)) && observed.text != TextRows::None {
            return Err(Error::Setting {
                name: "instructions",
                value: "given".into(),
                reason: "to a network that reads none".into(),
            });
        }
        match self {
            Model::State(net) => {
                let (out, tape) = net.forward(params, input)?;
                Ok((out, ModelTape::State(tape)))
            }
            Model::Image(net) => {
                let (out, tape) = net.forward(
                    params,
                    &ImageInput {
                        frames: observed.frames,
                        low_dim: input.global_cond,
                        sample: input.sample,
                        timesteps: input.timesteps,
                        horizon: input.horizon,
                    },
                )?;
                Ok((out, ModelTape::Image(tape)))
            }
            Model::Fused(net) => {
                let (out, tape) = net.forward(
                    params,
                    &FusedInput {
                        frames: observed.frames,
                        low_dim: input.global_cond,
                        text: observed.text,
                        sample: input.sample,
                        timesteps: input.timesteps,
                        horizon: input.horizon,
                    },
                )?;
                Ok((out, ModelTape::Fused(tape)))
            }
        }
    }

    /// Every parameter's gradient given the loss's gradient with respect to the prediction.
    pub(crate) fn backward(
        &self,
        params: &[f32],
        tape: &ModelTape,
        dout: &[f32],
    ) -> Result<Vec<f32>> {
        match (self, tape) {
            (Model::State(net), ModelTape::State(tape)) => net.backward(params, tape, dout),
            (Model::Image(net), ModelTape::Image(tape)) => net.backward(params, tape, dout),
            (Model::Fused(net), ModelTape::Fused(tape)) => net.backward(params, tape, dout),
            _ => unreachable!("a tape is only made by its own model's forward pass"),
        }
    }
}
