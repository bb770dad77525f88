//! The U-Net against PyTorch: the same network in torch (`train/python/unet_torch.py`) on shared
//! weights wrote its output and every parameter gradient to golden files
//! (`train/python/make_goldens.py`, run by hand with torch installed); here the hand-written pass
//! that training runs (`net.rs`) and the candle graph must reproduce them: relative L2 under 1e-5
//! for the output and 1e-4 for each gradient.

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};
use dpdata_train::nn::unet::{NetInput, Network};
use dpdata_train::nn::weights::Weights;
use dpdata_train::{CandleUnet, InferenceUnet, Preset};

fn goldens() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/goldens")
}

fn relative_l2(actual: &Tensor, expected: &Tensor) -> f64 {
    let a = actual
        .flatten_all()
        .expect("flat")
        .to_vec1::<f32>()
        .expect("a");
    let e = expected
        .flatten_all()
        .expect("flat")
        .to_vec1::<f32>()
        .expect("e");
    assert_eq!(a.len(), e.len());
    let diff: f64 = a
        .iter()
        .zip(&e)
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum();
    let norm: f64 = e.iter().map(|y| f64::from(*y).powi(2)).sum();
    (diff / norm.max(1e-30)).sqrt()
}

fn max_abs(t: &Tensor) -> f32 {
    t.flatten_all()
        .expect("flat")
        .to_vec1::<f32>()
        .expect("values")
        .iter()
        .fold(0.0, |m, v| m.max(v.abs()))
}

/// The tiny preset with the goldens' weights, and the goldens' inputs and outputs.
fn golden_case() -> (dpdata_train::UnetConfig, Weights, HashMap<String, Tensor>) {
    let config = Preset::Tiny.config(2, 40);
    let weights = Weights::load(
        &goldens().join("unet_tiny.weights.safetensors"),
        &config.param_specs(),
    )
    .expect("weights");
    let io: HashMap<String, Tensor> =
        candle_core::safetensors::load(goldens().join("unet_tiny.io.safetensors"), &Device::Cpu)
            .expect("io");
    (config, weights, io)
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .expect("values")
}

/// Checks the output (and the MSE loss against the golden target), then every parameter's
/// gradient, as `gradient(name)` gives it, against torch's.
fn check_against_goldens(
    label: &str,
    out: &Tensor,
    io: &HashMap<String, Tensor>,
    names: &[String],
    gradient: impl Fn(&str) -> Tensor,
) {
    let forward_error = relative_l2(out, &io["out"]);
    println!("{label}: forward relative L2 {forward_error:.2e}");
    assert!(
        forward_error < 1e-5,
        "{label}: forward relative L2 {forward_error}"
    );
    let mut worst = (0.0f64, String::new());
    let mut zero = 0;
    for name in names {
        let expected = io
            .get(&format!("grad.{name}"))
            .unwrap_or_else(|| panic!("golden has no grad.{name}"));
        let grad = gradient(name);
        if max_abs(expected) < 1e-6 {
            // A conv bias right before a GroupNorm of one channel per group has a true gradient of 0
            // (the norm cancels it): torch's values are rounding noise, so compare absolutely.
            assert!(
                max_abs(&grad) < 1e-6,
                "{label}: gradient of {name} should be 0"
            );
            zero += 1;
            continue;
        }
        let error = relative_l2(&grad, expected);
        assert!(
            error < 1e-4,
            "{label}: gradient of {name}: relative L2 {error}"
        );
        if error > worst.0 {
            worst = (error, name.clone());
        }
    }
    println!(
        "{label}: {} parameter gradients ({zero} exactly zero), worst relative L2 {:.2e} ({})",
        names.len(),
        worst.0,
        worst.1
    );
    assert!(
        zero < names.len() / 4,
        "{zero} zero gradients: the golden is degenerate"
    );
}

/// d mean((out - target)^2) / d out, as the DDPM objective's loss_grad gives it.
fn mse_gradient(out: &[f32], target: &[f32]) -> Vec<f32> {
    let n = out.len() as f32;
    out.iter()
        .zip(target)
        .map(|(o, t)| 2.0 * (o - t) / n)
        .collect()
}

/// Every parameter's name, in the network's layout order.
fn param_names(network: &Network) -> Vec<String> {
    network
        .layout()
        .specs()
        .iter()
        .map(|s| s.name.clone())
        .collect()
}

fn expected_loss(io: &HashMap<String, Tensor>) -> f32 {
    values(&io["loss"])[0]
}

/// What training runs: the plain-buffer network and its hand-written backward pass.
#[test]
fn hand_written_gradients_match_pytorch() {
    let (config, weights, io) = golden_case();
    let network = Network::new(&config).expect("network");
    let params = weights.flatten(network.layout()).expect("flat");
    let input = NetInput {
        sample: &values(&io["sample"]),
        timesteps: &values(&io["timestep"]),
        global_cond: &values(&io["global_cond"]),
        horizon: 16,
    };
    let (out, tape) = network.forward(&params, &input).expect("forward");
    let target = values(&io["target"]);
    let n = out.len() as f32;
    let loss: f32 = out
        .iter()
        .zip(&target)
        .map(|(o, t)| (o - t).powi(2))
        .sum::<f32>()
        / n;
    let expected = expected_loss(&io);
    assert!((loss - expected).abs() < 1e-5 * expected.abs().max(1.0));
    let dout = mse_gradient(&out, &target);
    let grads = network.backward(&params, &tape, &dout).expect("backward");
    let grads = Weights::from_flat(network.layout(), &grads, "").expect("grads");
    let out = Tensor::from_vec(out, (4, 16, 2), &Device::Cpu).expect("out");
    let names = param_names(&network);
    check_against_goldens("hand-written", &out, &io, &names, |name| {
        grads.get(name).expect("gradient")
    });
}

/// The candle graph (composite candle ops and candle's autograd), the reference the hand-written
/// pass is also checked against (`net.rs` tests).
#[test]
fn candle_graph_gradients_match_pytorch() {
    let (config, weights, io) = golden_case();
    let (bound, vars) = weights.to_vars().expect("vars");
    let unet = CandleUnet::new(&config, &bound).expect("unet");
    let timesteps = values(&io["timestep"]);
    let out = unet
        .forward(&io["sample"], &timesteps, &io["global_cond"])
        .expect("forward");
    let loss = (&out - &io["target"])
        .expect("diff")
        .sqr()
        .expect("sqr")
        .mean_all()
        .expect("mean");
    let expected = expected_loss(&io);
    let loss_value = loss.to_scalar::<f32>().expect("loss");
    assert!((loss_value - expected).abs() < 1e-5 * expected.abs().max(1.0));
    let grads = loss.backward().expect("backward");
    assert_eq!(vars.len(), config.param_specs().len());
    let names: Vec<String> = vars.iter().map(|(n, _)| n.clone()).collect();
    check_against_goldens("candle graph", &out, &io, &names, |name| {
        let (_, var) = vars.iter().find(|(n, _)| n == name).expect("var");
        grads.get(var.as_tensor()).expect("gradient").clone()
    });
}

#[test]
fn sampling_forward_pass_matches_pytorch() {
    let (config, weights, io) = golden_case();
    let unet = InferenceUnet::new(&config, &weights).expect("unet");
    let out = unet
        .forward(
            &values(&io["sample"]),
            &values(&io["timestep"]),
            &values(&io["global_cond"]),
            16,
        )
        .expect("forward");
    let out = Tensor::from_vec(out, (4, 16, 2), &Device::Cpu).expect("tensor");
    let error = relative_l2(&out, &io["out"]);
    println!("sampling forward relative L2 {error:.2e}");
    assert!(error < 1e-5, "sampling forward relative L2 {error}");
}

/// `--fusion cross`: every residual block attends to a context of 3 tokens of 8 values (2 heads)
/// after FiLM by a global condition of 8 (`train/python/make_cross_goldens.py`). The hand-written
/// pass reproduces torch's output, every parameter's gradient (the cross-attention's norms,
/// queries, keys and values, and outputs among them) and the condition's gradient, whose context
/// part is what the fusion's tokens train on.
#[test]
fn cross_attention_gradients_match_pytorch() {
    let mut config = Preset::Tiny.config(2, 8);
    config.context = Some(dpdata_train::nn::spec::ContextShape {
        tokens: 3,
        width: 8,
        heads: 2,
    });
    let weights = Weights::load(
        &goldens().join("unet_cross.weights.safetensors"),
        &config.param_specs(),
    )
    .expect("weights");
    let io: HashMap<String, Tensor> =
        candle_core::safetensors::load(goldens().join("unet_cross.io.safetensors"), &Device::Cpu)
            .expect("io");
    let network = Network::new(&config).expect("network");
    let params = weights.flatten(network.layout()).expect("flat");
    let input = NetInput {
        sample: &values(&io["sample"]),
        timesteps: &values(&io["timestep"]),
        global_cond: &values(&io["condition"]),
        horizon: 16,
    };
    let (out, tape) = network.forward(&params, &input).expect("forward");
    let dout = mse_gradient(&out, &values(&io["target"]));
    let (grads, dcondition) = network
        .backward_with_condition(&params, &tape, &dout)
        .expect("backward");
    let grads = Weights::from_flat(network.layout(), &grads, "").expect("grads");
    let out = Tensor::from_vec(out, (4, 16, 2), &Device::Cpu).expect("out");
    let names = param_names(&network);
    assert_eq!(
        names.iter().filter(|n| n.contains(".cross.")).count(),
        12 * 8,
        "every residual block attends"
    );
    check_against_goldens("cross", &out, &io, &names, |name| {
        grads.get(name).expect("gradient")
    });
    let dcondition = Tensor::from_vec(dcondition, (4, 32), &Device::Cpu).expect("dcondition");
    let error = relative_l2(&dcondition, &io["grad.condition"]);
    println!("cross: condition gradient relative L2 {error:.2e}");
    assert!(error < 1e-4, "condition gradient: relative L2 {error}");
    // The candle graph has no cross-attention, and says so.
    let (bound, _) = weights.to_vars().expect("vars");
    let refused = CandleUnet::new(&config, &bound).expect_err("no cross-attention in candle");
    assert!(refused.to_string().contains("cross-attention"), "{refused}");
}
