//! The fast network against the candle graph and finite differences, and its thread-count
//! determinism.

use candle_core::{Device, Tensor};
use dpdata_core::rng::Rng;

use super::*;
use crate::nn::spec::{Preset, ShapeOverrides};
use crate::nn::weights::Weights;
use crate::reference::CandleUnet;

/// Random weights (GroupNorm affines jittered away from 1 and 0) and inputs for `n` samples.
fn case(config: UnetConfig, n: usize) -> (UnetConfig, Weights, Vec<f32>, Vec<f32>, Vec<f32>) {
    let weights = Weights::init(&config.param_specs(), 7).expect("init");
    let mut rng = Rng::new(3);
    let weights = Weights::from_map(
        weights
            .iter()
            .map(|(name, t)| {
                let jitter: Vec<f32> = (0..t.elem_count())
                    .map(|_| 0.1 * rng.range(-1.0, 1.0) as f32)
                    .collect();
                let jitter = Tensor::from_vec(jitter, t.shape(), &Device::Cpu).expect("jitter");
                (name.clone(), (t + jitter).expect("add"))
            })
            .collect(),
    );
    let sample = (0..n * 16 * 2)
        .map(|_| rng.range(-2.0, 2.0) as f32)
        .collect();
    let cond = (0..n * 40).map(|_| rng.range(-1.0, 1.0) as f32).collect();
    let steps = (0..n).map(|i| (i * 37 % 100) as f32).collect();
    (config, weights, sample, steps, cond)
}

/// `work` on a pool of its own of `threads` threads.
pub(crate) fn on_threads<R: Send>(threads: usize, work: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool")
        .install(work)
}

/// `|actual - expected| / |expected|` over every value.
pub(crate) fn relative_l2(actual: &[f32], expected: &[f32]) -> f64 {
    let diff: f64 = actual
        .iter()
        .zip(expected)
        .map(|(a, b)| f64::from(a - b).powi(2))
        .sum();
    let norm: f64 = expected.iter().map(|b| f64::from(*b).powi(2)).sum();
    (diff / norm.max(1e-30)).sqrt()
}

/// The loss `sum(out * probe)` through both implementations: the outputs and every
/// parameter's gradient agree (the `small` preset at batch 3 covers wider layers and batch
/// reductions than the tiny goldens).
#[test]
fn gradients_match_the_candle_graph() {
    assert_gradients_match_the_candle_graph(Preset::Small.config(2, 40));
}

/// The same for shapes no preset has: kernels 3 and 7, two and four levels, other embeddings.
#[test]
fn gradients_match_the_candle_graph_for_other_shapes() {
    for shape in [
        ShapeOverrides {
            down_dims: Some(vec![16, 32]),
            step_embed_dim: Some(32),
            kernel_size: Some(3),
        },
        ShapeOverrides {
            down_dims: Some(vec![8, 16, 16, 24]),
            step_embed_dim: Some(256),
            kernel_size: Some(7),
        },
    ] {
        assert_gradients_match_the_candle_graph(shape.apply(Preset::Tiny.config(2, 40)));
    }
}

fn assert_gradients_match_the_candle_graph(config: UnetConfig) {
    let (config, weights, sample, steps, cond) = case(config, 3);
    let network = Network::new(&config).expect("network");
    let params = weights.flatten(network.layout()).expect("flat");
    let input = NetInput {
        sample: &sample,
        timesteps: &steps,
        global_cond: &cond,
        horizon: 16,
    };
    let (out, tape) = network.forward(&params, &input).expect("forward");
    let probe: Vec<f32> = (0..out.len())
        .map(|i| ((i * 7) % 11) as f32 / 11.0 - 0.5)
        .collect();
    let (grads, dcond) = network
        .backward_with_condition(&params, &tape, &probe)
        .expect("backward");

    let (bound, vars) = weights.to_vars().expect("vars");
    let unet = CandleUnet::new(&config, &bound).expect("unet");
    let cond_var = candle_core::Var::from_tensor(
        &Tensor::from_slice(&cond, (3, 40), &Device::Cpu).expect("c"),
    )
    .expect("var");
    let candle_out = unet
        .forward(
            &Tensor::from_slice(&sample, (3, 16, 2), &Device::Cpu).expect("x"),
            &steps,
            cond_var.as_tensor(),
        )
        .expect("candle forward");
    let probe_t = Tensor::from_slice(&probe, (3, 16, 2), &Device::Cpu).expect("probe");
    let loss = (&candle_out * &probe_t)
        .and_then(|t| t.sum_all())
        .expect("loss");
    let candle_grads = loss.backward().expect("backward");
    let candle_out = candle_out
        .flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .expect("v");
    assert!(relative_l2(&out, &candle_out) < 1e-5);
    let expected_dcond = candle_grads
        .get(cond_var.as_tensor())
        .and_then(|t| t.flatten_all().ok())
        .and_then(|t| t.to_vec1::<f32>().ok())
        .expect("candle condition gradient");
    let error = relative_l2(&dcond, &expected_dcond);
    assert!(
        error < 1e-4,
        "global condition gradient: relative L2 {error}"
    );
    let ours = Weights::from_flat(network.layout(), &grads, "").expect("unpack");
    let mut checked = 0;
    for (name, var) in &vars {
        let expected = candle_grads
            .get(var.as_tensor())
            .and_then(|t| t.flatten_all().ok())
            .and_then(|t| t.to_vec1::<f32>().ok())
            .expect("candle gradient");
        let ours = ours
            .get(name)
            .and_then(|t| Ok(t.flatten_all()?.to_vec1::<f32>()?))
            .expect("ours");
        let scale = expected.iter().fold(0f32, |m, v| m.max(v.abs()));
        if scale < 1e-6 {
            assert!(ours.iter().all(|v| v.abs() < 1e-5), "{name} should be ~0");
            continue;
        }
        let error = relative_l2(&ours, &expected);
        assert!(
            error < 1e-4,
            "gradient of {name} ({:?}): relative L2 {error}",
            config
        );
        checked += 1;
    }
    assert!(
        checked > vars.len() * 3 / 4,
        "{checked} of {} checked",
        vars.len()
    );
}

/// The same pass on one thread and on two gives bit-identical outputs and gradients, at a batch
/// where both kinds of parallel work split: the per-sample loops run in several tasks, and the
/// large products are cut into parts.
#[test]
fn results_do_not_depend_on_the_thread_count() {
    let batch = 256;
    let (config, weights, sample, steps, cond) = case(Preset::Small.config(2, 40), batch);
    // The first level: 16 steps of `c` channels per sample, its second conv a product of
    // (batch * 16) x (c * kernel) by (c * kernel) x c.
    let c = config.down_dims[0];
    assert!(
        batch > crate::backend::samples_per_task(16 * c),
        "the first level's per-sample loops fit one task"
    );
    assert!(
        batch * 16 * c * config.kernel_size * c >= 2 * crate::backend::matmul::PART_WORK,
        "the first level's products are not cut"
    );
    let network = Network::new(&config).expect("network");
    let params = weights.flatten(network.layout()).expect("flat");
    let run = |threads: usize| {
        on_threads(threads, || {
            let input = NetInput {
                sample: &sample,
                timesteps: &steps,
                global_cond: &cond,
                horizon: 16,
            };
            let (out, tape) = network.forward(&params, &input).expect("forward");
            let grads = network.backward(&params, &tape, &out).expect("backward");
            (out, grads)
        })
    };
    let (out1, grads1) = run(1);
    let (out2, grads2) = run(2);
    assert_eq!(out1, out2);
    assert_eq!(grads1, grads2);
}

#[test]
fn bad_sizes_are_errors_that_say_what_is_wrong() {
    let config = Preset::Tiny.config(2, 40);
    let network = Network::new(&config).expect("network");
    let params = vec![0.0; network.layout().total()];
    let input = NetInput {
        sample: &[0.0; 31],
        timesteps: &[0.0],
        global_cond: &[0.0; 40],
        horizon: 16,
    };
    let err = network.forward(&params, &input).expect_err("short sample");
    assert!(err.to_string().contains("31 sample values"), "{err}");
    let input = NetInput {
        sample: &[0.0; 32],
        ..input
    };
    let err = network
        .forward(&params[1..], &input)
        .expect_err("short params");
    assert!(err.to_string().contains("parameter values"), "{err}");
}
