//! Times one training step of an image-conditioned policy (batch 64, To 2, two cameras of 84x84
//! frames, each with its encoder, and the `small` U-Net on action chunks of 16 x 2 with a 2-value
//! state per step: noise, encoders and U-Net forward, MSE, the backward pass through all of them,
//! AdamW + EMA), and DDIM-16 inference for one observation (the frames encoded once, then 16 U-Net
//! passes), and prints JSON. `bench/image_step.py` runs it beside the same network in PyTorch.
//!
//! `cargo bench --workspace --bench image_step -- --encoder resnet18 --steps 5`

use std::time::Instant;

use dpdata_core::rng::Rng;
use dpdata_train::eval::policy::{denoise, Inference};
use dpdata_train::nn::vision::{EncoderKind, ImageConditionedNet, ImageInput};
use dpdata_train::nn::weights::Weights;
use dpdata_train::training::objective::Objective;
use dpdata_train::training::optim::{AdamW, AdamWConfig};
use dpdata_train::training::schedule::NoiseSchedule;
use dpdata_train::{InferenceUnet, Preset};

const OBS_HORIZON: usize = 2;
const LOW_DIM: usize = 2;
const CAMERAS: usize = 2;

mod support;
use support::{flag, median, ACTION_DIM, HORIZON};

fn main() -> dpdata_train::Result<()> {
    dpdata_train::prepare_process();
    let kind = EncoderKind::parse(&flag("--encoder", "resnet18"))?;
    let steps: usize = flag("--steps", "5").parse().unwrap_or(5).max(1);
    let batch: usize = flag("--batch", "64").parse().unwrap_or(64).max(1);
    let size: usize = flag("--size", "84").parse().unwrap_or(84);
    let encoder = kind.config(size, size, 3);
    let cameras: Vec<(String, _)> = (0..CAMERAS)
        .map(|i| (format!("camera{i}"), encoder.clone()))
        .collect();
    let unet = Preset::Small.config(
        ACTION_DIM,
        OBS_HORIZON * (CAMERAS * encoder.features + LOW_DIM),
    );
    let net = ImageConditionedNet::new(&unet, &cameras, OBS_HORIZON, LOW_DIM)?;
    let weights = Weights::init(net.layout().specs(), 0)?;
    let mut optimizer = AdamW::new(AdamWConfig::default(), weights.flatten(net.layout())?);
    let schedule = NoiseSchedule::squaredcos_cap_v2(100);
    let mut rng = Rng::new(1);
    let mut uniform =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect() };
    let frame_len = size * size * 3;
    let frames: Vec<Vec<f32>> = (0..CAMERAS)
        .map(|_| uniform(batch * OBS_HORIZON * frame_len))
        .collect();
    let low_dim = uniform(batch * OBS_HORIZON * LOW_DIM);
    let actions = uniform(batch * HORIZON * ACTION_DIM);
    let frame_refs: Vec<&[f32]> = frames.iter().map(Vec::as_slice).collect();
    let mut rng = Rng::new(2);
    let [step, forward, backward, optimizer_s] = support::timed_steps(1, steps, |marks| {
        // The objective draws the noise and steps; the condition comes from the encoders, so it
        // is given no observation rows.
        let shape = (batch, HORIZON, ACTION_DIM);
        let noisy = Objective::Ddpm.batch(&schedule, (&[], &actions), shape, &mut rng)?;
        let input = ImageInput {
            frames: &frame_refs,
            low_dim: &low_dim,
            sample: &noisy.sample,
            timesteps: &noisy.timesteps,
            horizon: HORIZON,
        };
        marks.mark();
        let (prediction, tape) = net.forward(&optimizer.params, &input)?;
        let (_, dprediction) = Objective::Ddpm.loss_grad(&prediction, &noisy)?;
        marks.mark();
        let grads = net.backward(&optimizer.params, &tape, &dprediction)?;
        drop(tape);
        marks.mark();
        optimizer.step(&grads, 1e-4)
    })?;
    let one: Vec<&[f32]> = frames
        .iter()
        .map(|f| &f[..OBS_HORIZON * frame_len])
        .collect();
    let unet_weights =
        Weights::from_flat(net.unet().layout(), net.unet_params(&optimizer.ema)?, "")?;
    let inference_unet = InferenceUnet::new(&unet, &unet_weights)?;
    let mut ddim = Vec::new();
    for i in 0..7 {
        let start = Instant::now();
        let cond = net.condition(&optimizer.ema, &one, &low_dim[..OBS_HORIZON * LOW_DIM], 1)?;
        denoise(
            &inference_unet,
            &schedule,
            Objective::Ddpm,
            &cond,
            HORIZON,
            Inference::Ddim(16),
            i,
        )?;
        if i >= 2 {
            ddim.push(start.elapsed().as_secs_f64());
        }
    }
    println!(
        "{{\"encoder\": \"{}\", \"threads\": {}, \"batch\": {batch}, \"size\": {size}, \"params\": {}, \"train_step_s\": {step:.5}, \"forward_s\": {forward:.5}, \"backward_s\": {backward:.5}, \"optimizer_s\": {optimizer_s:.5}, \"ddim16_s\": {:.5}}}",
        kind.name(),
        rayon::current_num_threads(),
        net.layout().total(),
        median(ddim)
    );
    Ok(())
}
