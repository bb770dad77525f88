//! The network a run trains ([`Model`]): the U-Net on the stacked low-dim state, or the cameras'
//! encoders and the U-Net ([`ImageConditionedNet`]), behind one forward and backward pass.

use crate::error::Result;
use crate::net::{NetInput, Network, Tape};
use crate::run::RunFile;
use crate::spec::ParamLayout;
use crate::vision::{ImageConditionedNet, ImageInput, ImageTape};

/// The network of a run.
#[derive(Debug, Clone)]
pub(crate) enum Model {
    /// Conditioned on the stacked low-dim state.
    State(Network),
    /// Conditioned on camera frames and the low-dim state.
    Image(ImageConditionedNet),
}

/// What [`Model::forward`] keeps for [`Model::backward`].
#[derive(Debug)]
pub(crate) enum ModelTape {
    State(Tape),
    Image(ImageTape),
}

impl Model {
    /// The network `run` describes.
    pub(crate) fn for_run(run: &RunFile) -> Result<Model> {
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
        }
    }

    /// The prediction for `input`, whose `global_cond` is the stacked normalized low-dim state;
    /// `frames` holds each camera's prepared frames (empty for a state-only model).
    pub(crate) fn forward(
        &self,
        params: &[f32],
        input: &NetInput,
        frames: &[&[f32]],
    ) -> Result<(Vec<f32>, ModelTape)> {
        match self {
            Model::State(net) => {
                let (out, tape) = net.forward(params, input)?;
                Ok((out, ModelTape::State(tape)))
            }
            Model::Image(net) => {
                let (out, tape) = net.forward(
                    params,
                    &ImageInput {
                        frames,
                        low_dim: input.global_cond,
                        sample: input.sample,
                        timesteps: input.timesteps,
                        horizon: input.horizon,
                    },
                )?;
                Ok((out, ModelTape::Image(tape)))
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
            _ => unreachable!("a tape is only made by its own model's forward pass"),
        }
    }
}
