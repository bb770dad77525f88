//! The U-Net against PyTorch: the same network in torch (`train/python/unet_torch.py`) on shared
//! weights wrote its output and every parameter gradient to golden files
//! (`train/python/make_goldens.py`, run by hand with torch installed); here candle must reproduce
//! them: relative L2 under 1e-5 for the output and 1e-4 for each gradient.

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};
use dpdata_train::weights::Weights;
use dpdata_train::{InferenceUnet, Preset, Unet};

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

#[test]
fn forward_and_every_gradient_match_pytorch() {
    let config = Preset::Tiny.config(2, 40);
    let specs = config.param_specs();
    let weights =
        Weights::load(&goldens().join("unet_tiny.weights.safetensors"), &specs).expect("weights");
    let io: HashMap<String, Tensor> =
        candle_core::safetensors::load(goldens().join("unet_tiny.io.safetensors"), &Device::Cpu)
            .expect("io");
    let (bound, vars) = weights.to_vars().expect("vars");
    let unet = Unet::new(&config, &bound).expect("unet");
    let timesteps = io["timestep"].to_vec1::<f32>().expect("timesteps");
    let out = unet
        .forward(&io["sample"], &timesteps, &io["global_cond"])
        .expect("forward");
    let forward_error = relative_l2(&out, &io["out"]);
    println!("forward relative L2 {forward_error:.2e}");
    assert!(forward_error < 1e-5, "forward relative L2 {forward_error}");
    let loss = (&out - &io["target"])
        .expect("diff")
        .sqr()
        .expect("sqr")
        .mean_all()
        .expect("mean");
    let expected_loss = io["loss"]
        .flatten_all()
        .expect("f")
        .to_vec1::<f32>()
        .expect("l")[0];
    let loss_value = loss.to_scalar::<f32>().expect("loss");
    assert!((loss_value - expected_loss).abs() < 1e-5 * expected_loss.abs().max(1.0));
    let grads = loss.backward().expect("backward");
    let mut worst = (0.0f64, String::new());
    let mut zero = 0;
    for (name, var) in &vars {
        let expected = io
            .get(&format!("grad.{name}"))
            .unwrap_or_else(|| panic!("golden has no grad.{name}"));
        let grad = grads.get(var.as_tensor()).expect("gradient");
        if max_abs(expected) < 1e-6 {
            // A conv bias right before a GroupNorm of one channel per group has a true gradient of 0
            // (the norm cancels it): torch's values are rounding noise, so compare absolutely.
            assert!(max_abs(grad) < 1e-6, "gradient of {name} should be 0");
            zero += 1;
            continue;
        }
        let error = relative_l2(grad, expected);
        assert!(error < 1e-4, "gradient of {name}: relative L2 {error}");
        if error > worst.0 {
            worst = (error, name.clone());
        }
    }
    assert_eq!(vars.len(), specs.len());
    println!(
        "{} parameter gradients ({zero} exactly zero), worst relative L2 {:.2e} ({})",
        vars.len(),
        worst.0,
        worst.1
    );
    assert!(
        zero < vars.len() / 4,
        "{zero} zero gradients: the golden is degenerate"
    );
}

#[test]
fn sampling_forward_pass_matches_pytorch() {
    let config = Preset::Tiny.config(2, 40);
    let weights = Weights::load(
        &goldens().join("unet_tiny.weights.safetensors"),
        &config.param_specs(),
    )
    .expect("weights");
    let io: HashMap<String, Tensor> =
        candle_core::safetensors::load(goldens().join("unet_tiny.io.safetensors"), &Device::Cpu)
            .expect("io");
    let unet = InferenceUnet::new(&config, &weights).expect("unet");
    let values = |name: &str| {
        io[name]
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .expect(name)
    };
    let out = unet
        .forward(
            &values("sample"),
            &values("timestep"),
            &values("global_cond"),
            16,
        )
        .expect("forward");
    let out = Tensor::from_vec(out, (4, 16, 2), &Device::Cpu).expect("tensor");
    let error = relative_l2(&out, &io["out"]);
    println!("sampling forward relative L2 {error:.2e}");
    assert!(error < 1e-5, "sampling forward relative L2 {error}");
}
