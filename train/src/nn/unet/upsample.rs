//! diffusion_policy's Upsample1d as its polyphase rewrite.

use crate::backend::bias::add_into;
use crate::backend::bias::{add_bias, add_bias_grad};
use crate::backend::im2col::Windows;
use crate::backend::matmul::{product, Mat};
use crate::error::Result;
use crate::nn::spec::{ParamLayout, Slot, UpsampleSpec};

/// diffusion_policy's Upsample1d, `ConvTranspose1d(C, C, 4, 2, 1)` (weight kept as `(C_in, 4, C_out)`), as its polyphase rewrite:
/// `y[2m] = x[m-1] W3 + x[m] W1`, `y[2m+1] = x[m] W2 + x[m+1] W0`, one product of the three-tap
/// windows with a `(3 C, 2 C)` block matrix.
#[derive(Debug, Clone)]
pub(super) struct Upsample {
    pub(super) weight: Slot,
    pub(super) bias: Slot,
    pub(super) channels: usize,
}

/// Row `tap * C + i`, column `phase * C + o` of the block matrix: which torch tap feeds it.
pub(super) fn upsample_tap(tap: usize, phase: usize) -> Option<usize> {
    match (tap, phase) {
        (0, 0) => Some(3),
        (1, 0) => Some(1),
        (1, 1) => Some(2),
        (2, 1) => Some(0),
        _ => None,
    }
}

impl Upsample {
    pub(super) fn new(layout: &ParamLayout, spec: &UpsampleSpec) -> Result<Upsample> {
        Ok(Upsample {
            weight: layout.slot(&spec.weight.name)?,
            bias: layout.slot(&spec.bias.name)?,
            channels: spec.channels,
        })
    }

    pub(super) fn windows(&self, batch: usize, len: usize) -> Windows {
        Windows {
            batch,
            len,
            channels: self.channels,
            kernel: 3,
            pad: 1,
            stride: 1,
        }
    }

    pub(super) fn blocks(&self, p: &[f32]) -> Vec<f32> {
        let c = self.channels;
        let w = self.weight.of(p);
        let mut blocks = vec![0.0; 3 * c * 2 * c];
        for tap in 0..3 {
            for phase in 0..2 {
                let Some(k) = upsample_tap(tap, phase) else {
                    continue;
                };
                for i in 0..c {
                    blocks[(tap * c + i) * 2 * c + phase * c..][..c]
                        .copy_from_slice(&w[(i * 4 + k) * c..][..c]);
                }
            }
        }
        blocks
    }

    /// `(B, L, C)` to `(B, 2 L, C)`, with what the backward pass needs.
    pub(super) fn forward(
        &self,
        p: &[f32],
        x: &[f32],
        batch: usize,
        len: usize,
    ) -> (Vec<f32>, UpsampleTape) {
        let c = self.channels;
        let tape = UpsampleTape {
            cols: self.windows(batch, len).gather(x),
            blocks: self.blocks(p),
        };
        let mut y = product(
            Mat::new(&tape.cols, batch * len, 3 * c),
            Mat::new(&tape.blocks, 3 * c, 2 * c),
        );
        add_bias(&mut y, self.bias.of(p));
        (y, tape)
    }

    pub(super) fn backward(
        &self,
        tape: &UpsampleTape,
        batch: usize,
        len: usize,
        dy: &[f32],
        g: &mut [f32],
    ) -> Vec<f32> {
        let c = self.channels;
        let rows = batch * len;
        let dblocks = product(
            Mat::new(&tape.cols, rows, 3 * c).t(),
            Mat::new(dy, rows, 2 * c),
        );
        let dw = self.weight.of_mut(g);
        for tap in 0..3 {
            for phase in 0..2 {
                let Some(k) = upsample_tap(tap, phase) else {
                    continue;
                };
                for i in 0..c {
                    let row = &dblocks[(tap * c + i) * 2 * c + phase * c..][..c];
                    add_into(&mut dw[(i * 4 + k) * c..][..c], row);
                }
            }
        }
        add_bias_grad(self.bias.of_mut(g), dy);
        let dcols = product(
            Mat::new(dy, rows, 2 * c),
            Mat::new(&tape.blocks, 3 * c, 2 * c).t(),
        );
        self.windows(batch, len).scatter(&dcols)
    }
}

/// What [`Upsample::forward`] keeps: the input's three-tap windows and the block matrix.
#[derive(Debug)]
pub(super) struct UpsampleTape {
    pub(super) cols: Vec<f32>,
    pub(super) blocks: Vec<f32>,
}
