//! Data-parallel training passes: a batch of more than [`SHARD_ROWS`] rows is cut into equal shards
//! whose forward and backward passes run side by side on rayon's threads, and the shards' parameter
//! gradients are summed in shard order.
//!
//! Within one pass, a `small` network's products and per-sample loops are too short to keep two
//! threads busy: every loop hands work to the other thread and waits for it, hundreds of times a
//! step. Whole shards hand over once per pass. The cut depends only on the batch size, so the
//! weights do not depend on the thread count; a batch of at most [`SHARD_ROWS`] rows is one shard
//! and trains exactly as an unsharded pass.

use std::ops::Range;

use rayon::prelude::*;

use crate::error::Result;
use crate::nn::fusion::TextRows;
use crate::nn::unet::NetInput;
use crate::training::model::{Model, ModelTape, Observed};

/// The most rows one shard of a training batch holds.
pub(crate) const SHARD_ROWS: usize = 64;

/// What [`forward`] keeps for [`backward`]: each shard's rows and tape.
#[derive(Debug)]
pub(crate) struct ShardedTape {
    rows: usize,
    shards: Vec<(Range<usize>, ModelTape)>,
}

/// `rows` cut into the fewest shards of at most [`SHARD_ROWS`], their sizes differing by at most one.
fn shard_ranges(rows: usize) -> Vec<Range<usize>> {
    let count = rows.div_ceil(SHARD_ROWS).max(1);
    let (size, extra) = (rows / count, rows % count);
    let mut start = 0;
    (0..count)
        .map(|i| {
            let end = start + size + usize::from(i < extra);
            let range = start..end;
            start = end;
            range
        })
        .collect()
}

/// The values of `range`'s rows in `values`, which holds `rows` rows of equal width.
fn rows_of<'a>(values: &'a [f32], rows: usize, range: &Range<usize>) -> &'a [f32] {
    let width = values.len() / rows.max(1);
    &values[range.start * width..range.end * width]
}

/// The model's prediction for `input` (and each camera's `frames` and the instructions `text`, one
/// row per batch row), shard by shard, with the tape [`backward`] needs.
pub(crate) fn forward(
    model: &Model,
    params: &[f32],
    input: &NetInput,
    (frames, text): (&[Vec<f32>], TextRows),
) -> Result<(Vec<f32>, ShardedTape)> {
    let rows = input.timesteps.len();
    let passes = shard_ranges(rows)
        .into_par_iter()
        .map(|range| {
            let shard = NetInput {
                sample: rows_of(input.sample, rows, &range),
                timesteps: &input.timesteps[range.clone()],
                global_cond: rows_of(input.global_cond, rows, &range),
                horizon: input.horizon,
            };
            let frames: Vec<&[f32]> = frames
                .iter()
                .map(|camera| rows_of(camera, rows, &range))
                .collect();
            let observed = Observed {
                frames: &frames,
                text: text.rows(rows, range.clone()),
            };
            let (prediction, tape) = model.forward(params, &shard, observed)?;
            Ok((prediction, (range, tape)))
        })
        .collect::<Result<Vec<_>>>()?;
    let (predictions, shards): (Vec<Vec<f32>>, _) = passes.into_iter().unzip();
    Ok((predictions.concat(), ShardedTape { rows, shards }))
}

/// Every parameter's gradient given the loss's gradient `dout` with respect to the whole batch's
/// prediction: each shard's gradient, summed in shard order.
pub(crate) fn backward(
    model: &Model,
    params: &[f32],
    tape: &ShardedTape,
    dout: &[f32],
) -> Result<Vec<f32>> {
    let grads = tape
        .shards
        .par_iter()
        .map(|(range, shard)| model.backward(params, shard, rows_of(dout, tape.rows, range)))
        .collect::<Result<Vec<_>>>()?;
    let mut grads = grads.into_iter();
    let mut total = grads.next().unwrap_or_default();
    for shard in grads {
        total.iter_mut().zip(&shard).for_each(|(sum, g)| *sum += g);
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use dpdata_core::rng::Rng;

    use super::*;
    use crate::nn::spec::Preset;
    use crate::nn::unet::tests::{on_threads, relative_l2};
    use crate::nn::unet::Network;
    use crate::nn::vision::two_camera_net;
    use crate::nn::weights::Weights;

    #[test]
    fn shards_cover_the_batch_in_order_and_differ_by_at_most_one_row() {
        assert_eq!(shard_ranges(32), vec![0..32]);
        assert_eq!(shard_ranges(64), vec![0..64]);
        assert_eq!(shard_ranges(128), vec![0..64, 64..128]);
        assert_eq!(shard_ranges(130), vec![0..44, 44..87, 87..130]);
        assert_eq!(shard_ranges(256).len(), 4);
        assert_eq!(shard_ranges(0), vec![0..0]);
    }

    /// `model`'s sharded passes over `rows` rows of random chunks (16 x 2), condition values
    /// (`cond_width` a row) and `frames` against one pass over the whole batch: the same prediction
    /// and gradient (up to the order of the sums) in `shards` shards, and the same bits on one
    /// thread as on two.
    fn assert_shards_match_one_pass(
        (model, params): (&Model, &[f32]),
        (rows, cond_width): (usize, usize),
        (frames, text): (&[Vec<f32>], TextRows),
        shards: usize,
    ) {
        let mut rng = Rng::new(11);
        let (sample, cond) = (
            uniform(&mut rng, rows * 16 * 2),
            uniform(&mut rng, rows * cond_width),
        );
        let timesteps: Vec<f32> = (0..rows).map(|i| (i * 37 % 100) as f32).collect();
        let input = NetInput {
            sample: &sample,
            timesteps: &timesteps,
            global_cond: &cond,
            horizon: 16,
        };
        let whole_frames: Vec<&[f32]> = frames.iter().map(Vec::as_slice).collect();
        let observed = Observed {
            frames: &whole_frames,
            text,
        };
        let (whole, tape) = model.forward(params, &input, observed).expect("forward");
        let whole_grads = model.backward(params, &tape, &whole).expect("backward");
        let sharded = |threads: usize| {
            on_threads(threads, || {
                let (out, tape) = forward(model, params, &input, (frames, text)).expect("forward");
                assert_eq!(tape.shards.len(), shards);
                let grads = backward(model, params, &tape, &out).expect("backward");
                (out, grads)
            })
        };
        let (out, grads) = sharded(1);
        let error = relative_l2(&out, &whole);
        assert!(error < 1e-5, "predictions differ by {error}");
        let error = relative_l2(&grads, &whole_grads);
        assert!(error < 1e-4, "gradients differ by {error}");
        assert!(grads.iter().any(|g| *g != 0.0));
        assert_eq!(sharded(2), (out, grads));
    }

    fn uniform(rng: &mut Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect()
    }

    #[test]
    fn sharded_state_passes_equal_one_pass_over_the_batch() {
        let config = Preset::Tiny.config(2, 6);
        let network = Network::new(&config).expect("network");
        let params = Weights::init(&config.param_specs(), 5)
            .and_then(|w| w.flatten(network.layout()))
            .expect("params");
        assert_shards_match_one_pass(
            (&Model::State(network), &params),
            (150, 6),
            (&[], TextRows::None),
            3,
        );
    }

    /// Two cameras' frames (two per row) are cut with their rows.
    #[test]
    fn sharded_image_passes_equal_one_pass_over_the_batch() {
        let (rows, to, low_dim) = (70, 2, 2);
        let (net, params) = two_camera_net(to, low_dim);
        let mut rng = Rng::new(9);
        let frames = vec![
            uniform(&mut rng, rows * to * 12 * 12 * 3),
            uniform(&mut rng, rows * to * 10 * 10 * 3),
        ];
        assert_shards_match_one_pass(
            (&Model::Image(net), &params),
            (rows, to * low_dim),
            (&frames, TextRows::None),
            2,
        );
    }

    /// A fused network's instructions (rows of its learned table) are cut with their rows, and the
    /// table's gradient sums over the shards.
    #[test]
    fn sharded_fused_passes_equal_one_pass_over_the_batch() {
        let (rows, to, low_dim) = (130, 2, 3);
        let (net, params) = crate::nn::fusion::tests::state_table_net(to, low_dim, 3);
        let tasks: Vec<usize> = (0..rows).map(|r| r * 7 % 3).collect();
        assert_shards_match_one_pass(
            (&Model::Fused(Box::new(net)), &params),
            (rows, to * low_dim),
            (&[], TextRows::Tasks(&tasks)),
            3,
        );
    }
}
