//! The fusion against PyTorch: the same module in torch (`train/python/fusion_torch.py`) on shared
//! weights wrote its pooled condition, every parameter gradient and each input's gradient to golden
//! files (`train/python/make_fusion_goldens.py`, run by hand with torch installed); the hand-written
//! pass (`fusion`) must reproduce them: relative L2 under 1e-5 for the output and 1e-4 for each
//! gradient.

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use dpdata_train::nn::fusion::{Fusion, FusionConfig};
use dpdata_train::nn::weights::Weights;

mod common;
use common::{golden, relative_l2, values};

#[test]
fn fusion_matches_pytorch() {
    // The shapes make_fusion_goldens.py used.
    let fusion = Fusion::new(&FusionConfig {
        width: 16,
        heads: 4,
        layers: 2,
        inputs: vec![10, 6, 12],
        keep_tokens: false,
    })
    .expect("fusion");
    let weights = Weights::load(
        &golden("fusion.weights.safetensors"),
        fusion.layout().specs(),
    )
    .expect("weights");
    let io: HashMap<String, Tensor> =
        candle_core::safetensors::load(golden("fusion.io.safetensors"), &Device::Cpu).expect("io");
    let params = weights.flatten(fusion.layout()).expect("flat");
    let inputs: Vec<Vec<f32>> = (0..3).map(|k| values(&io[&format!("input.{k}")])).collect();
    let views: Vec<&[f32]> = inputs.iter().map(Vec::as_slice).collect();
    let (out, tape) = fusion.forward(&params, &views).expect("forward");
    let forward_error = relative_l2(&out, &values(&io["out"]));
    println!("fusion: output relative L2 {forward_error:.2e}");
    assert!(forward_error < 1e-5, "output off by {forward_error}");

    let (grads, dinputs) = fusion
        .backward(&params, &tape, &values(&io["dout"]))
        .expect("backward");
    let grads = Weights::from_flat(fusion.layout(), &grads, "").expect("grads");
    let mut worst = (0.0, String::new());
    let mut check = |name: String, actual: &[f32]| {
        let error = relative_l2(actual, &values(&io[&format!("grad.{name}")]));
        assert!(error < 1e-4, "gradient of {name}: relative L2 {error}");
        if error > worst.0 {
            worst = (error, name);
        }
    };
    for spec in fusion.layout().specs() {
        check(
            spec.name.clone(),
            &values(&grads.get(&spec.name).expect("gradient")),
        );
    }
    for (k, d) in dinputs.iter().enumerate() {
        check(format!("input.{k}"), d);
    }
    println!(
        "fusion: {} parameter and 3 input gradients, worst relative L2 {:.2e} ({})",
        fusion.layout().specs().len(),
        worst.0,
        worst.1
    );
}
