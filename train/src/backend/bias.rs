//! Bias sums and element-wise adds over row-major buffers, in row order.

/// Adds `bias` to every row of `y` (rows of `bias.len()` values).
pub(crate) fn add_bias(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
    }
}

/// Adds `values` to `target`, element by element.
pub(crate) fn add_into(target: &mut [f32], values: &[f32]) {
    target.iter_mut().zip(values).for_each(|(t, v)| *t += v);
}

/// Adds the column sums of `dy` (rows of `grad.len()` values) to `grad`, in row order.
pub(crate) fn add_bias_grad(grad: &mut [f32], dy: &[f32]) {
    for row in dy.chunks_exact(grad.len()) {
        grad.iter_mut().zip(row).for_each(|(g, d)| *g += d);
    }
}
