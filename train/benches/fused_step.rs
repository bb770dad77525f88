//! Times one training step of a policy that reads an instruction (batch 256, Push-T low-dim shapes:
//! action 16 x 2, state window 2 x 20, a frozen MiniLM vector of 384 per row; noise, forward, MSE,
//! backward, AdamW + EMA) under `--fusion pooled` or `cross` (fusion width 256, 4 heads, 1 layer),
//! or the same network without the instruction (`--fusion none`: the state window its one token,
//! pooled), and prints JSON. `bench/fused_step.py` runs it beside the same networks in PyTorch.
//!
//! `cargo bench --workspace --bench fused_step -- --preset small --fusion cross --steps 10`

use dpdata_core::rng::Rng;
use dpdata_train::nn::fusion::{
    FusedInput, FusedNet, FusionMode, FusionSettings, TextRows, TextShape,
};
use dpdata_train::nn::weights::Weights;
use dpdata_train::training::objective::Objective;
use dpdata_train::training::optim::{AdamW, AdamWConfig};
use dpdata_train::training::schedule::NoiseSchedule;
use dpdata_train::Preset;

const BATCH: usize = 256;
const OBS_HORIZON: usize = 2;
const LOW_DIM: usize = 20;
const TEXT_DIM: usize = 384;

mod support;
use support::{flag, ACTION_DIM, HORIZON};

fn main() -> dpdata_train::Result<()> {
    dpdata_train::prepare_process();
    let preset = Preset::parse(&flag("--preset", "small"))?;
    let steps: usize = flag("--steps", "10").parse().unwrap_or(10).max(1);
    let fusion = flag("--fusion", "pooled");
    let (mode, text) = match fusion.as_str() {
        "none" => (FusionMode::Pooled, TextShape::None),
        name => (FusionMode::from_name(name)?, TextShape::Vectors(TEXT_DIM)),
    };
    let settings = FusionSettings {
        mode,
        ..FusionSettings::default()
    };
    let mut unet = preset.config(ACTION_DIM, settings.width);
    unet.context = settings.context(1 + usize::from(text != TextShape::None));
    let net = FusedNet::new(&unet, &[], (OBS_HORIZON, LOW_DIM), text, Some(&settings))?;
    let weights = Weights::init(net.layout().specs(), 0)?;
    let mut optimizer = AdamW::new(AdamWConfig::default(), weights.flatten(net.layout())?);
    let schedule = NoiseSchedule::squaredcos_cap_v2(100);
    let mut rng = Rng::new(1);
    let mut uniform =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect() };
    let actions = uniform(BATCH * HORIZON * ACTION_DIM);
    let obs = uniform(BATCH * OBS_HORIZON * LOW_DIM);
    let vectors = uniform(BATCH * TEXT_DIM);
    let mut rng = Rng::new(2);
    let [step, forward, backward, optimizer_s] = support::timed_steps(2, steps, |marks| {
        let shape = (BATCH, HORIZON, ACTION_DIM);
        let batch = Objective::Ddpm.batch(&schedule, (&obs, &actions), shape, &mut rng)?;
        let input = FusedInput {
            frames: &[],
            low_dim: &batch.cond,
            text: match text {
                TextShape::None => TextRows::None,
                _ => TextRows::Vectors(&vectors),
            },
            sample: &batch.sample,
            timesteps: &batch.timesteps,
            horizon: HORIZON,
        };
        marks.mark();
        let (prediction, tape) = net.forward(&optimizer.params, &input)?;
        let (_, dprediction) = Objective::Ddpm.loss_grad(&prediction, &batch)?;
        marks.mark();
        let grads = net.backward(&optimizer.params, &tape, &dprediction)?;
        drop(tape);
        marks.mark();
        optimizer.step(&grads, 1e-4)
    })?;
    println!(
        "{{\"preset\": \"{}\", \"fusion\": \"{fusion}\", \"threads\": {}, \"params\": {}, \"train_step_s\": {step:.5}, \"forward_s\": {forward:.5}, \"backward_s\": {backward:.5}, \"optimizer_s\": {optimizer_s:.5}}}",
        flag("--preset", "small"),
        rayon::current_num_threads(),
        net.layout().total(),
    );
    Ok(())
}
