//! The networks, on plain f32 buffers with hand-written backward passes over `backend`: the
//! ConditionalUnet1D defined once (`spec`) and run (`unet`, one file per layer, with the
//! attention and LayerNorm the fusion shares), bound to fixed weights for sampling (`infer`);
//! the image encoders (`vision`); the fusion of the inputs by self-attention (`fusion`);
//! safetensors in and out (`weights`).

pub mod fusion;
pub mod infer;
pub mod spec;
pub mod unet;
pub mod vision;
pub mod weights;

/// Asserts that `analytic`, a backward pass's gradient of parameter `i`, matches the central
/// difference of `loss` at `params` (step 1e-2) within 2e-3 + 2e-2 |analytic|; `what` names it.
#[cfg(test)]
pub(crate) fn assert_central_difference(
    loss: &dyn Fn(&[f32]) -> f64,
    params: &[f32],
    i: usize,
    analytic: f32,
    what: &str,
) {
    let h = 1e-2f32;
    let (mut up, mut down) = (params.to_vec(), params.to_vec());
    up[i] += h;
    down[i] -= h;
    let numeric = (loss(&up) - loss(&down)) / f64::from(2.0 * h);
    let analytic = f64::from(analytic);
    assert!(
        (numeric - analytic).abs() < 2e-3 + 2e-2 * analytic.abs(),
        "{what}: finite differences {numeric}, backward {analytic}"
    );
}
