//! One level of the down or up path: two residual blocks, then a down- or upsampling (or neither).

use super::block::Conv;
use super::residual::{CondGrads, Pass, Residual, ResidualTape};
use super::upsample::{Upsample, UpsampleTape};
use crate::backend::bias::add_into;
use crate::error::Result;
use crate::nn::spec::{LevelSpec, ParamLayout, ResampleSpec};

/// A level's two residual blocks and what follows them.
#[derive(Debug, Clone)]
pub(super) struct Level {
    pub(super) blocks: [Residual; 2],
    pub(super) resample: Resample,
}

/// What follows a level's two residual blocks.
#[derive(Debug, Clone)]
pub(super) enum Resample {
    /// The deepest down level: nothing.
    Keep,
    /// Downsample1d: a stride-2 convolution.
    Down(Conv),
    /// Upsample1d: the transposed convolution.
    Up(Upsample),
}

impl Level {
    pub(super) fn new(layout: &ParamLayout, spec: &LevelSpec) -> Result<Level> {
        Ok(Level {
            blocks: [
                Residual::new(layout, &spec.blocks[0])?,
                Residual::new(layout, &spec.blocks[1])?,
            ],
            resample: match &spec.resample {
                ResampleSpec::Keep => Resample::Keep,
                ResampleSpec::Down(conv) => Resample::Down(Conv::new(layout, conv)?),
                ResampleSpec::Up(upsample) => Resample::Up(Upsample::new(layout, upsample)?),
            },
        })
    }

    /// The two residual blocks, then the resampling: the next input and the tape.
    pub(super) fn forward(&self, pass: &Pass, x: Vec<f32>, len: usize) -> (Vec<f32>, LevelTape) {
        let (p, batch) = (pass.p, pass.batch);
        let (h, t0) = self.blocks[0].forward(pass, x, len);
        let (h, t1) = self.blocks[1].forward(pass, h, len);
        let (next, resample) = match &self.resample {
            Resample::Keep => (h.clone(), ResampleTape::Keep),
            Resample::Down(conv) => {
                let cols = conv.windows(batch, len).gather(&h);
                let next = conv.forward_cols(p, &cols, batch, len);
                (next, ResampleTape::Down { cols })
            }
            Resample::Up(upsample) => {
                let (next, tape) = upsample.forward(p, &h, batch, len);
                (next, ResampleTape::Up(tape))
            }
        };
        let tape = LevelTape {
            blocks: [t0, t1],
            output: h,
            resample,
            len,
        };
        (next, tape)
    }

    /// The length after resampling.
    pub(super) fn next_len(&self, len: usize) -> usize {
        match &self.resample {
            Resample::Keep => len,
            Resample::Down(conv) => conv.out_len(len),
            Resample::Up(_) => 2 * len,
        }
    }

    /// The gradient of the level's input from that of its next input (`dnext`) and, where its
    /// output was also a skip connection, the skip's gradient.
    pub(super) fn backward(
        &self,
        pass: &Pass,
        tape: &LevelTape,
        dnext: Vec<f32>,
        dskip: Option<&[f32]>,
        dcond: &mut CondGrads,
        g: &mut [f32],
    ) -> Vec<f32> {
        let (p, batch, len) = (pass.p, pass.batch, tape.len);
        let mut dh = match (&self.resample, &tape.resample) {
            (Resample::Down(conv), ResampleTape::Down { cols }) => {
                conv.backward(p, cols, batch, len, &dnext, g)
            }
            (Resample::Up(upsample), ResampleTape::Up(up)) => {
                upsample.backward(up, batch, len, &dnext, g)
            }
            (Resample::Keep, ResampleTape::Keep) => dnext,
            _ => unreachable!("a level's tape comes from the same level's forward pass"),
        };
        if let Some(dskip) = dskip {
            add_into(&mut dh, dskip);
        }
        let dh = self.blocks[1].backward(pass, &tape.blocks[1], &dh, len, dcond, g);
        self.blocks[0].backward(pass, &tape.blocks[0], &dh, len, dcond, g)
    }
}

#[derive(Debug)]
pub(super) struct LevelTape {
    pub(super) blocks: [ResidualTape; 2],
    /// The level's output before down- or upsampling.
    pub(super) output: Vec<f32>,
    pub(super) resample: ResampleTape,
    pub(super) len: usize,
}

/// What a level's resampling keeps, as [`Resample`].
#[derive(Debug)]
pub(super) enum ResampleTape {
    Keep,
    /// The windows of the stride-2 convolution.
    Down {
        cols: Vec<f32>,
    },
    Up(UpsampleTape),
}
