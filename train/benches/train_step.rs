//! Times one training step (batch 256, Push-T low-dim shapes: action 16 x 2, condition 2 x 20; noise,
//! forward, MSE, backward, AdamW + EMA) and DDIM-16 inference for one observation, and prints JSON.
//! `bench/train_step.py` runs it beside the same network in PyTorch and prints the ratios.
//!
//! `cargo bench --workspace --bench train_step -- --preset small --steps 10`

use std::time::Instant;

use dpdata_core::rng::Rng;
use dpdata_train::eval::policy::{denoise, Inference};
use dpdata_train::nn::unet::{NetInput, Network};
use dpdata_train::nn::weights::Weights;
use dpdata_train::training::objective::Objective;
use dpdata_train::training::optim::{AdamW, AdamWConfig};
use dpdata_train::training::schedule::NoiseSchedule;
use dpdata_train::{InferenceUnet, Preset};

const BATCH: usize = 256;
const COND: usize = 40;

mod support;
use support::{flag, median, ACTION_DIM, HORIZON};

fn main() -> dpdata_train::Result<()> {
    // As the dpdata binary does, while this is the only thread.
    dpdata_train::prepare_process();
    let preset = Preset::parse(&flag("--preset", "small"))?;
    let steps: usize = flag("--steps", "10").parse().unwrap_or(10).max(1);
    let config = preset.config(ACTION_DIM, COND);
    let schedule = NoiseSchedule::squaredcos_cap_v2(100);
    let network = Network::new(&config)?;
    let weights = Weights::init(network.layout().specs(), 0)?;
    let mut optimizer = AdamW::new(AdamWConfig::default(), weights.flatten(network.layout())?);
    let mut rng = Rng::new(1);
    let actions: Vec<f32> = (0..BATCH * HORIZON * ACTION_DIM)
        .map(|_| rng.range(-1.0, 1.0) as f32)
        .collect();
    let obs: Vec<f32> = (0..BATCH * COND)
        .map(|_| rng.range(-1.0, 1.0) as f32)
        .collect();
    let [step, forward, backward, optimizer_s] = support::timed_steps(2, steps, |marks| {
        let shape = (BATCH, HORIZON, ACTION_DIM);
        let batch = Objective::Ddpm.batch(&schedule, (&obs, &actions), shape, &mut rng)?;
        let input = NetInput {
            sample: &batch.sample,
            timesteps: &batch.timesteps,
            global_cond: &batch.cond,
            horizon: HORIZON,
        };
        marks.mark();
        let (prediction, tape) = network.forward(&optimizer.params, &input)?;
        let (_, dprediction) = Objective::Ddpm.loss_grad(&prediction, &batch)?;
        marks.mark();
        let grads = network.backward(&optimizer.params, &tape, &dprediction)?;
        drop(tape);
        marks.mark();
        optimizer.step(&grads, 1e-4)
    })?;
    let inference_weights = Weights::from_flat(network.layout(), &optimizer.ema, "")?;
    let unet = InferenceUnet::new(&config, &inference_weights)?;
    let one_obs = &obs[..COND];
    let mut ddim = Vec::new();
    for i in 0..12 {
        let start = Instant::now();
        denoise(
            &unet,
            &schedule,
            Objective::Ddpm,
            one_obs,
            HORIZON,
            Inference::Ddim(16),
            i,
        )?;
        if i >= 2 {
            ddim.push(start.elapsed().as_secs_f64());
        }
    }
    println!(
        "{{\"preset\": \"{}\", \"threads\": {}, \"params\": {}, \"train_step_s\": {step:.5}, \"forward_s\": {forward:.5}, \"backward_s\": {backward:.5}, \"optimizer_s\": {optimizer_s:.5}, \"ddim16_s\": {:.5}}}",
        flag("--preset", "small"),
        rayon::current_num_threads(),
        config.param_count(),
        median(ddim)
    );
    Ok(())
}
