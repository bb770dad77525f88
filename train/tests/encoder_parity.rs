//! The image encoders against PyTorch: the same networks in torch (`train/python/encoder_torch.py`)
//! on shared weights wrote their features and every parameter gradient to golden files
//! (`train/python/make_encoder_goldens.py`, run by hand with torch installed); the hand-written
//! passes (`vision`) must reproduce them: relative L2 under 1e-5 for the features and 1e-4 for
//! each gradient.

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use dpdata_train::nn::vision::{Encoder, EncoderConfig, EncoderKind};
use dpdata_train::nn::weights::Weights;

mod common;
use common::{golden, relative_l2, values};

/// The shapes `make_encoder_goldens.py` used.
fn golden_config(kind: EncoderKind) -> EncoderConfig {
    let (height, width, base_width, group_size) = match kind {
        EncoderKind::Small => (24, 20, 8, 4),
        EncoderKind::Resnet18 => (48, 40, 4, 2),
    };
    EncoderConfig {
        kind,
        height,
        width,
        channels: 3,
        base_width,
        group_size,
        keypoints: 8,
        features: 16,
    }
}

fn check_against_torch(kind: EncoderKind) {
    let config = golden_config(kind);
    let encoder = Encoder::new(&config).expect("encoder");
    let name = kind.name();
    let weights = Weights::load(
        &golden(&format!("encoder_{name}.weights.safetensors")),
        encoder.layout().specs(),
    )
    .expect("weights");
    let io: HashMap<String, Tensor> = candle_core::safetensors::load(
        golden(&format!("encoder_{name}.io.safetensors")),
        &Device::Cpu,
    )
    .expect("io");
    let params = weights.flatten(encoder.layout()).expect("flat");
    let (out, tape) = encoder
        .forward(&params, &values(&io["frames"]))
        .expect("forward");
    let forward_error = relative_l2(&out, &values(&io["out"]));
    println!("{name}: features relative L2 {forward_error:.2e}");
    assert!(
        forward_error < 1e-5,
        "{name}: features off by {forward_error}"
    );

    let grads = encoder
        .backward(&params, &tape, &values(&io["dout"]))
        .expect("backward");
    let grads = Weights::from_flat(encoder.layout(), &grads, "").expect("grads");
    let mut worst = (0.0, String::new());
    for spec in encoder.layout().specs() {
        let expected = values(&io[&format!("grad.{}", spec.name)]);
        let actual = values(&grads.get(&spec.name).expect("gradient"));
        if spec.name == "pool.nets.bias" {
            // A shift of all of a map's logits, which the softmax ignores: the gradient is zero
            // (torch's values are rounding noise, under 1e-7).
            let largest = actual.iter().fold(0f32, |m, v| m.max(v.abs()));
            assert!(largest < 1e-6, "{name}: pool.nets.bias gradient {largest}");
            continue;
        }
        let error = relative_l2(&actual, &expected);
        assert!(
            error < 1e-4,
            "{name}: gradient of {}: relative L2 {error}",
            spec.name
        );
        if error > worst.0 {
            worst = (error, spec.name.clone());
        }
    }
    println!(
        "{name}: {} parameter gradients, worst relative L2 {:.2e} ({})",
        encoder.layout().specs().len(),
        worst.0,
        worst.1
    );
}

#[test]
fn small_encoder_matches_pytorch() {
    check_against_torch(EncoderKind::Small);
}

#[test]
fn resnet18_encoder_matches_pytorch() {
    check_against_torch(EncoderKind::Resnet18);
}

/// The same features and gradients on one thread and on two, bit for bit, at diffusion_policy's
/// shape, where the per-frame loops run in several tasks, the products are cut into parts and the
/// batch runs in groups of frames (16 at 84x84: 17 frames make 2 groups, the last of one frame); and
/// a frame's features are the same in the batch as alone.
#[test]
fn results_do_not_depend_on_the_thread_count() {
    let config = EncoderKind::Resnet18.config(84, 84, 3);
    let encoder = Encoder::new(&config).expect("encoder");
    let params = Weights::init(encoder.layout().specs(), 3)
        .and_then(|w| w.flatten(encoder.layout()))
        .expect("params");
    let frames: Vec<f32> = (0..17 * encoder.frame_len())
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let (out, tape) = encoder.forward(&params, &frames).expect("forward");
            let dout: Vec<f32> = out.iter().map(|v| v * 0.5 - 0.1).collect();
            let grads = encoder.backward(&params, &tape, &dout).expect("backward");
            (out, grads)
        })
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one, two);
    let last = &frames[16 * encoder.frame_len()..];
    let (alone, _) = encoder.forward(&params, last).expect("forward");
    let in_batch = &one.0[16 * config.features..];
    assert!(
        relative_l2(&alone, in_batch) < 1e-6,
        "{alone:?} vs {in_batch:?}"
    );
}

#[test]
fn frames_of_the_wrong_size_are_errors_that_say_so() {
    let encoder = Encoder::new(&golden_config(EncoderKind::Small)).expect("encoder");
    let params = vec![0.0; encoder.layout().total()];
    let message = encoder
        .forward(&params, &vec![0.0; encoder.frame_len() + 5])
        .expect_err("an error")
        .to_string();
    assert!(
        message.contains("24x20x3 frames")
            && message.contains(&format!("{}", encoder.frame_len() + 5)),
        "{message}"
    );
    let message = encoder
        .forward(&params[1..], &[])
        .expect_err("an error")
        .to_string();
    assert!(message.contains("parameter"), "{message}");
}
