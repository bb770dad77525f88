//! The activations fused into the kernels: Mish (with a branch-free `e^x` that vectorizes), ReLU
//! and the identity, each a type so that every pass compiles to its own loop.

/// `e^x` in f32 (Cephes' `expf`: `x = n ln 2 + r`, a degree-5 polynomial in `r`; relative error
/// about 1e-7), branch-free so that loops over it vectorize. Clamped to [-87, 88].
#[inline(always)]
fn exp(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer, kept in the low bits
    let x = x.clamp(-87.0, 88.0);
    let rounded = x * std::f32::consts::LOG2_E + ROUND;
    let n = rounded - ROUND;
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let poly = ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 0.166_666_65)
        * r
        + 0.5;
    let e = poly * r * r + r + 1.0;
    // 2^n from the bits of `rounded + 127` (n + 127 in the low mantissa bits, moved to the
    // exponent field): no float-to-int conversion, which would not vectorize as well.
    e * f32::from_bits((rounded + 127.0).to_bits() << 23)
}

/// Mish of one value (`x * tanh(softplus(x))`, the identity above 20 where they agree in f32):
/// `x n / (n + 2)` with `n = e^x (e^x + 2)`.
#[inline(always)]
pub(crate) fn mish(x: f32) -> f32 {
    let e = exp(x.min(20.0));
    let n = e * (e + 2.0);
    let y = x * n / (n + 2.0);
    if x > 20.0 {
        x
    } else {
        y
    }
}

/// The derivative of [`mish`] (finite everywhere, unlike the composite formula's).
#[inline(always)]
pub(crate) fn mish_grad(x: f32) -> f32 {
    let e = exp(x.min(20.0));
    let n = e * (e + 2.0);
    let w = n / (n + 2.0);
    let sigmoid = e / (1.0 + e);
    let d = w + x * (1.0 - w * w) * sigmoid;
    if x > 20.0 {
        1.0
    } else {
        d
    }
}

/// The activation fused into a [`GroupNorm`] pass: its value and its slope at a pre-activation
/// value (a type, so each pass compiles to its own vectorized loop).
pub(crate) trait Activation: Sync {
    /// The activation of `x`.
    fn value(x: f32) -> f32;
    /// Its derivative at `x`.
    fn slope(x: f32) -> f32;
}

/// Mish ([`mish`]), the U-Net's and the small image encoder's.
pub(crate) struct Mish;

impl Activation for Mish {
    #[inline(always)]
    fn value(x: f32) -> f32 {
        mish(x)
    }

    #[inline(always)]
    fn slope(x: f32) -> f32 {
        mish_grad(x)
    }
}

/// ReLU, ResNet's (slope 0 at 0, as torch's).
pub(crate) struct Relu;

impl Activation for Relu {
    #[inline(always)]
    fn value(x: f32) -> f32 {
        x.max(0.0)
    }

    #[inline(always)]
    fn slope(x: f32) -> f32 {
        if x > 0.0 {
            1.0
        } else {
            0.0
        }
    }
}

/// No activation (a norm whose output is summed with a residual first).
pub(crate) struct Identity;

impl Activation for Identity {
    #[inline(always)]
    fn value(x: f32) -> f32 {
        x
    }

    #[inline(always)]
    fn slope(_: f32) -> f32 {
        1.0
    }
}
