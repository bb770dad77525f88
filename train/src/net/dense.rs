//! The Linear layer with torch's `(outputs, inputs)` weight.

use crate::error::Result;
use crate::kernels::{add_bias, add_bias_grad, matmul, product, Mat};
use crate::spec::{LinearSpec, ParamLayout, ParamSpec, Slot};

/// A Linear layer with torch's `(outputs, inputs)` weight.
#[derive(Debug, Clone)]
pub(super) struct Dense {
    pub(super) weight: Slot,
    pub(super) bias: Slot,
    pub(super) inputs: usize,
    pub(super) outputs: usize,
}

impl Dense {
    pub(super) fn new(layout: &ParamLayout, spec: &LinearSpec) -> Result<Dense> {
        Dense::of(
            layout,
            [&spec.weight, &spec.bias],
            spec.inputs,
            spec.outputs,
        )
    }

    /// The product of `inputs` values with the weight `(outputs, inputs)`, then the bias: a Linear
    /// layer, or a convolution on its windows.
    pub(super) fn of(
        layout: &ParamLayout,
        [weight, bias]: [&ParamSpec; 2],
        inputs: usize,
        outputs: usize,
    ) -> Result<Dense> {
        Ok(Dense {
            weight: layout.slot(&weight.name)?,
            bias: layout.slot(&bias.name)?,
            inputs,
            outputs,
        })
    }

    pub(super) fn weight<'a>(&self, p: &'a [f32]) -> Mat<'a> {
        Mat::new(self.weight.of(p), self.outputs, self.inputs)
    }

    /// `x W^T + b` for `rows` rows of `x`.
    pub(super) fn forward(&self, p: &[f32], x: &[f32], rows: usize) -> Vec<f32> {
        let mut y = product(Mat::new(x, rows, self.inputs), self.weight(p).t());
        add_bias(&mut y, self.bias.of(p));
        y
    }

    /// Adds the weight and bias gradients for input `x` and output gradient `dy`; returns `dx`.
    pub(super) fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        dy: &[f32],
        rows: usize,
        g: &mut [f32],
    ) -> Vec<f32> {
        let (dw, db) = Slot::pair_mut(g, self.weight, self.bias);
        matmul(
            dw,
            Mat::new(dy, rows, self.outputs).t(),
            Mat::new(x, rows, self.inputs),
            true,
        );
        add_bias_grad(db, dy);
        product(Mat::new(dy, rows, self.outputs), self.weight(p))
    }
}
