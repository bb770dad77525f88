//! The U-Net's one definition: its shape ([`UnetConfig`], the [`Preset`]s; `config`), the network
//! as a typed tree of layers whose leaves hold every parameter's torch `state_dict` name, shape and
//! initialisation ([`UnetSpec`], [`UnetConfig::param_specs`] generated from it; `tree`), the flat
//! layout the fast network trains on ([`ParamLayout`], with [`pack`]/[`unpack`] to and from
//! torch's layout; `layout`) and the step embedding. The fast network (`net`) and the candle
//! reference graph (`reference::unet`, tests and the `reference` feature only) walk the tree for their
//! parameters; the checkpoint code (`weights`, `run`) reads the list and the layout.

mod config;
mod layout;
mod tree;

pub use config::{ContextShape, Preset, ShapeOverrides, UnetConfig};
pub use layout::{pack, unpack, Init, ParamLayout, ParamSpec, Slot};
pub(crate) use tree::{linear, norm, weight_and_bias};
pub use tree::{
    ConvBlockSpec, ConvSpec, CrossSpec, LevelSpec, LinearSpec, NormSpec, ResampleSpec,
    ResidualSpec, UnetSpec, UpsampleSpec,
};

/// The sinusoidal embedding of the diffusion steps, sin half first (`f_i = exp(-i ln(10000) / (half -
/// 1))`), `timesteps.len() x dim` row-major.
pub fn step_embedding_values(timesteps: &[f32], dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half as f64 - 1.0);
    let mut values = Vec::with_capacity(timesteps.len() * dim);
    for t in timesteps {
        let t = f64::from(*t);
        let freqs = (0..half).map(|i| (-(i as f64) * scale).exp() * t);
        let freqs: Vec<f64> = freqs.collect();
        values.extend(freqs.iter().map(|a| a.sin() as f32));
        values.extend(freqs.iter().map(|a| a.cos() as f32));
    }
    values
}
