//! The U-Net bound to fixed weights for sampling: [`crate::nn::unet::Network`]'s forward pass on a
//! flat copy of the weights (the batch of samples folded into each matrix product, the large ones
//! split between threads by gemm, so results do not depend on the thread count). Tested against
//! the candle forward and the PyTorch goldens.

use crate::error::Result;
use crate::nn::spec::UnetConfig;
use crate::nn::unet::{NetInput, Network};
use crate::nn::weights::Weights;

/// The U-Net bound to fixed weights for sampling.
#[derive(Debug, Clone)]
pub struct InferenceUnet {
    network: Network,
    params: Vec<f32>,
}

impl InferenceUnet {
    /// Copies `weights` (the names of [`UnetConfig::param_specs`]) into the flat layout the pass uses.
    pub fn new(config: &UnetConfig, weights: &Weights) -> Result<InferenceUnet> {
        let network = Network::new(config)?;
        let params = weights.flatten(network.layout())?;
        Ok(InferenceUnet { network, params })
    }

    /// The network's configuration.
    pub fn config(&self) -> &UnetConfig {
        self.network.config()
    }

    /// The prediction for `n` samples (`n x horizon x input_dim`, row-major), each with its
    /// diffusion step and its row of `global_cond` (`n x global_cond_dim`).
    pub fn forward(
        &self,
        sample: &[f32],
        timesteps: &[f32],
        global_cond: &[f32],
        horizon: usize,
    ) -> Result<Vec<f32>> {
        let input = NetInput {
            sample,
            timesteps,
            global_cond,
            horizon,
        };
        Ok(self.network.forward(&self.params, &input)?.0)
    }
}
