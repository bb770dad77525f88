//! The Linear layer with torch's `(outputs, inputs)` weight.

use crate::backend::bias::{add_bias, add_bias_grad};
use crate::backend::matmul::{matmul, product, Mat};
use crate::error::Result;
use crate::nn::spec::{LinearSpec, ParamLayout, ParamSpec, Slot};

/// A Linear layer with torch's `(outputs, inputs)` weight.
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    pub(crate) weight: Slot,
    pub(crate) bias: Slot,
    pub(crate) inputs: usize,
    pub(crate) outputs: usize,
}

impl Dense {
    pub(crate) fn new(layout: &ParamLayout, spec: &LinearSpec) -> Result<Dense> {
        Dense::of(
            layout,
            [&spec.weight, &spec.bias],
            spec.inputs,
            spec.outputs,
        )
    }

    /// The product of `inputs` values with the weight `(outputs, inputs)`, then the bias: a Linear
    /// layer, or a convolution on its windows.
    pub(crate) fn of(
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

    pub(crate) fn weight<'a>(&self, p: &'a [f32]) -> Mat<'a> {
        Mat::new(self.weight.of(p), self.outputs, self.inputs)
    }

    /// `x W^T + b` for `rows` rows of `x`.
    pub(crate) fn forward(&self, p: &[f32], x: &[f32], rows: usize) -> Vec<f32> {
        let mut y = product(Mat::new(x, rows, self.inputs), self.weight(p).t());
        add_bias(&mut y, self.bias.of(p));
        y
    }

    /// Adds the weight and bias gradients for input `x` and output gradient `dy`; returns `dx`.
    pub(crate) fn backward(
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
