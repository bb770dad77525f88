//! The fusion's backward pass against central differences of its forward pass.

use super::*;
use dpdata_core::rng::Rng;

fn uniform(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect()
}

/// Two layers of two heads over three inputs of different widths, every parameter random (so that
/// the norms' scales and the attention's biases matter too).
fn small() -> (Fusion, Vec<f32>, Vec<Vec<f32>>) {
    let fusion = Fusion::new(&FusionConfig {
        width: 8,
        heads: 2,
        layers: 2,
        inputs: vec![5, 3, 4],
        keep_tokens: false,
    })
    .expect("fusion");
    let mut rng = Rng::new(3);
    let params = uniform(&mut rng, fusion.layout().total());
    let rows = 3;
    let inputs = [5, 3, 4].map(|w| uniform(&mut rng, rows * w)).to_vec();
    (fusion, params, inputs)
}

/// A batch of three rows at steps 3, 50 and 97, without cameras: the state window `low`, the
/// instruction `text` and a noisy chunk of 16 steps `sample`.
fn camera_free<'a>(low: &'a [f32], text: TextRows<'a>, sample: &'a [f32]) -> FusedInput<'a> {
    FusedInput {
        frames: &[],
        low_dim: low,
        text,
        sample,
        timesteps: &[3.0, 50.0, 97.0],
        horizon: 16,
    }
}

#[test]
fn gradients_match_finite_differences() {
    let (fusion, params, inputs) = small();
    let views: Vec<&[f32]> = inputs.iter().map(Vec::as_slice).collect();
    let mut rng = Rng::new(11);
    let probe = uniform(&mut rng, 3 * 8);
    let loss = |p: &[f32], inputs: &[&[f32]]| -> f64 {
        let (out, _) = fusion.forward(p, inputs).expect("forward");
        out.iter().zip(&probe).map(|(o, w)| f64::from(o * w)).sum()
    };
    let (_, tape) = fusion.forward(&params, &views).expect("forward");
    let (grads, dinputs) = fusion.backward(&params, &tape, &probe).expect("backward");
    assert_eq!(grads.len(), fusion.layout().total());
    let h = 1e-2f32;
    let close = |numeric: f64, analytic: f64, what: &str| {
        assert!(
            (numeric - analytic).abs() < 1e-3 + 1e-2 * analytic.abs(),
            "{what}: finite differences {numeric}, backward {analytic}"
        );
    };
    for spec in fusion.layout().specs() {
        let slot = fusion.layout().slot(&spec.name).expect("slot");
        for i in [
            slot.start,
            slot.start + slot.len / 2,
            slot.start + slot.len - 1,
        ] {
            let (mut up, mut down) = (params.clone(), params.clone());
            up[i] += h;
            down[i] -= h;
            let numeric = (loss(&up, &views) - loss(&down, &views)) / f64::from(2.0 * h);
            close(
                numeric,
                f64::from(grads[i]),
                &format!("{}[{}]", spec.name, i - slot.start),
            );
        }
    }
    for (k, input) in inputs.iter().enumerate() {
        for i in [0, input.len() / 2, input.len() - 1] {
            let (mut up, mut down) = (inputs.clone(), inputs.clone());
            up[k][i] += h;
            down[k][i] -= h;
            let at =
                |v: &Vec<Vec<f32>>| loss(&params, &v.iter().map(Vec::as_slice).collect::<Vec<_>>());
            let numeric = (at(&up) - at(&down)) / f64::from(2.0 * h);
            close(
                numeric,
                f64::from(dinputs[k][i]),
                &format!("input {k}[{i}]"),
            );
        }
    }
}

#[test]
fn every_token_reaches_the_condition_and_rows_stay_apart() {
    let (fusion, params, inputs) = small();
    let views: Vec<&[f32]> = inputs.iter().map(Vec::as_slice).collect();
    let (base, _) = fusion.forward(&params, &views).expect("forward");
    // Changing row 1's instruction (input 2) moves row 1's condition only.
    let mut changed = inputs.clone();
    changed[2][4..8].iter_mut().for_each(|v| *v = -*v);
    let views: Vec<&[f32]> = changed.iter().map(Vec::as_slice).collect();
    let (moved, _) = fusion.forward(&params, &views).expect("forward");
    assert_eq!(base[..8], moved[..8]);
    assert_eq!(base[16..], moved[16..]);
    assert!(base[8..16]
        .iter()
        .zip(&moved[8..16])
        .any(|(a, b)| (a - b).abs() > 1e-3));
}

#[test]
fn shapes_are_checked() {
    let (fusion, params, inputs) = small();
    let short: Vec<&[f32]> = vec![&inputs[0], &inputs[1][1..], &inputs[2]];
    assert!(fusion.forward(&params, &short).is_err());
    assert!(fusion
        .forward(&params[1..], &[&inputs[0], &inputs[1], &inputs[2]])
        .is_err());
    let bad = FusionConfig {
        heads: 3,
        ..FusionConfig::new(&FusionSettings::default(), vec![4])
    };
    assert!(Fusion::new(&bad)
        .expect_err("3 heads do not divide 256")
        .to_string()
        .contains("divide"));
}

/// A fused network over `to` states of `low_dim` values and a learned table of `tasks`
/// instructions (8 wide), pooled by a fusion of width 8 (2 heads, one layer) into the tiny U-Net on
/// 16 x 2 chunks, with random parameters.
pub(crate) fn state_table_net(to: usize, low_dim: usize, tasks: usize) -> (FusedNet, Vec<f32>) {
    fused_net(
        &[],
        (to, low_dim),
        TextShape::Table { tasks, dim: 8 },
        Some(&small_fusion()),
    )
}

fn small_fusion() -> FusionSettings {
    FusionSettings {
        width: 8,
        heads: 2,
        ..FusionSettings::default()
    }
}

fn fused_net(
    cameras: &[(String, crate::nn::vision::EncoderConfig)],
    (to, low_dim): (usize, usize),
    text: TextShape,
    fusion: Option<&FusionSettings>,
) -> (FusedNet, Vec<f32>) {
    let per_step: usize = cameras.iter().map(|(_, c)| c.features).sum::<usize>() + low_dim;
    let cond = fusion.map_or(to * per_step + text.dim(), |f| f.width);
    let mut unet = crate::nn::spec::Preset::Tiny.config(2, cond);
    let tokens = cameras.len() + usize::from(low_dim > 0) + usize::from(text.dim() > 0);
    unet.context = fusion.and_then(|f| f.context(tokens));
    let net = FusedNet::new(&unet, cameras, (to, low_dim), text, fusion).expect("net");
    let params = uniform(&mut Rng::new(5), net.layout().total())
        .into_iter()
        .map(|v| v * 0.5)
        .collect();
    (net, params)
}

/// `net`'s backward pass against central differences of its forward pass on `input`, at a few
/// values of each parameter named.
fn assert_fused_gradients(net: &FusedNet, params: &[f32], input: &FusedInput, names: &[&str]) {
    let rows = input.timesteps.len();
    let probe = uniform(&mut Rng::new(17), rows * 16 * 2);
    let loss = |p: &[f32]| -> f64 {
        let (out, _) = net.forward(p, input).expect("forward");
        out.iter().zip(&probe).map(|(o, w)| f64::from(o * w)).sum()
    };
    let (_, tape) = net.forward(params, input).expect("forward");
    let grads = net.backward(params, &tape, &probe).expect("backward");
    assert_eq!(grads.len(), net.layout().total());
    for name in names {
        let slot = net.layout().slot(name).expect("slot");
        for i in [
            slot.start,
            slot.start + slot.len / 2,
            slot.start + slot.len - 1,
        ] {
            let what = format!("{name}[{}]", i - slot.start);
            crate::nn::assert_central_difference(&loss, params, i, grads[i], &what);
        }
    }
}

/// The state window and the table's rows as tokens, pooled: the table's rows get the gradient of
/// the rows of their task (and the task no row uses gets none).
#[test]
fn a_pooled_state_and_table_network_has_the_gradients_of_its_loss() {
    let (to, low_dim, rows) = (2, 3, 4);
    let (net, params) = state_table_net(to, low_dim, 3);
    let mut rng = Rng::new(9);
    let low = uniform(&mut rng, rows * to * low_dim);
    let sample = uniform(&mut rng, rows * 16 * 2);
    let tasks = [0, 2, 0, 2];
    let input = FusedInput {
        frames: &[],
        low_dim: &low,
        text: TextRows::Tasks(&tasks),
        sample: &sample,
        timesteps: &[3.0, 50.0, 97.0, 20.0],
        horizon: 16,
    };
    assert_fused_gradients(
        &net,
        &params,
        &input,
        &[
            "fusion.proj.0.weight",
            "fusion.proj.1.bias",
            "fusion.layers.0.attn.in_proj_weight",
            "fusion.norm.weight",
            "text.table",
            "final_conv.1.bias",
        ],
    );
    let (_, tape) = net.forward(&params, &input).expect("forward");
    let grads = net.backward(&params, &tape, &sample).expect("backward");
    let table = net.layout().slot("text.table").expect("table");
    let row = |t: usize| &grads[table.start + t * 8..][..8];
    assert!(row(1).iter().all(|g| *g == 0.0), "task 1 is in no row");
    assert!(row(0).iter().any(|g| *g != 0.0) && row(2).iter().any(|g| *g != 0.0));
    let unknown = FusedInput {
        text: TextRows::Tasks(&[0, 3, 0, 0]),
        ..input
    };
    let error = net.forward(&params, &unknown).expect_err("task 3 of 3");
    assert!(error.to_string().contains("instructions"), "{error}");
}

/// Two cameras, the state and a frozen encoder's vectors as four tokens: the encoders get their
/// gradient through the fusion.
#[test]
fn a_pooled_camera_network_with_vectors_has_the_gradients_of_its_loss() {
    let (to, low_dim, rows) = (2, 2, 3);
    let cameras = crate::nn::vision::conditioned_tests::two_cameras();
    let fusion = small_fusion();
    let (net, params) = fused_net(
        &cameras,
        (to, low_dim),
        TextShape::Vectors(5),
        Some(&fusion),
    );
    let mut rng = Rng::new(9);
    let top = uniform(&mut rng, rows * to * 12 * 12 * 3);
    let wrist = uniform(&mut rng, rows * to * 10 * 10 * 3);
    let low = uniform(&mut rng, rows * to * low_dim);
    let text = uniform(&mut rng, rows * 5);
    let sample = uniform(&mut rng, rows * 16 * 2);
    let frames: [&[f32]; 2] = [&top, &wrist];
    let input = FusedInput {
        frames: &frames,
        low_dim: &low,
        text: TextRows::Vectors(&text),
        sample: &sample,
        timesteps: &[3.0, 50.0, 97.0],
        horizon: 16,
    };
    assert_fused_gradients(
        &net,
        &params,
        &input,
        &[
            "obs_encoder.top.linear.weight",
            "obs_encoder.wrist.backbone.2.norm.bias",
            "fusion.proj.3.weight",
            "fusion.layers.0.attn.out_proj.weight",
            "final_conv.1.bias",
        ],
    );
    assert_eq!(
        net.layout().slot("fusion.proj.0.weight").expect("slot").len,
        8 * to * 6
    );
    assert_eq!(
        net.layout().slot("fusion.proj.2.weight").expect("slot").len,
        8 * to * low_dim
    );
}

/// `--fusion concat` with an instruction: the vector after the state window, as wide as both.
#[test]
fn a_concatenated_instruction_has_the_gradients_of_its_loss() {
    let (to, low_dim, rows) = (2, 3, 3);
    let (net, params) = fused_net(&[], (to, low_dim), TextShape::Vectors(4), None);
    assert_eq!(net.unet().config().global_cond_dim, to * low_dim + 4);
    let mut rng = Rng::new(9);
    let low = uniform(&mut rng, rows * to * low_dim);
    let text = uniform(&mut rng, rows * 4);
    let sample = uniform(&mut rng, rows * 16 * 2);
    let input = camera_free(&low, TextRows::Vectors(&text), &sample);
    assert_fused_gradients(
        &net,
        &params,
        &input,
        &[
            "down_modules.0.0.cond_encoder.1.weight",
            "final_conv.1.bias",
        ],
    );
    let cond = net
        .condition(&params, &[], &low, TextRows::Vectors(&text), rows)
        .expect("condition");
    assert_eq!(&cond[..to * low_dim], &low[..to * low_dim]);
    assert_eq!(&cond[to * low_dim..to * low_dim + 4], &text[..4]);
    let plain = FusedNet::new(
        &crate::nn::spec::Preset::Tiny.config(2, 6),
        &[],
        (to, low_dim),
        TextShape::None,
        None,
    )
    .expect_err("concat without an instruction");
    assert!(plain.to_string().contains("plain network"), "{plain}");
}

/// `--fusion cross`: the state window and a table's row fused, pooled into FiLM and attended to by
/// every residual block; the fused tokens get their gradient from both ways in.
#[test]
fn a_cross_attending_network_has_the_gradients_of_its_loss() {
    let (to, low_dim, rows) = (2, 3, 3);
    let fusion = FusionSettings {
        mode: FusionMode::Cross,
        ..small_fusion()
    };
    let (net, params) = fused_net(
        &[],
        (to, low_dim),
        TextShape::Table { tasks: 2, dim: 8 },
        Some(&fusion),
    );
    let context = net.unet().config().context.expect("a context");
    assert_eq!((context.tokens, context.width), (2, 8));
    let mut rng = Rng::new(9);
    let low = uniform(&mut rng, rows * to * low_dim);
    let sample = uniform(&mut rng, rows * 16 * 2);
    let tasks = [1, 0, 1];
    let input = camera_free(&low, TextRows::Tasks(&tasks), &sample);
    assert_fused_gradients(
        &net,
        &params,
        &input,
        &[
            "down_modules.0.0.cross.q.weight",
            "down_modules.1.1.cross.kv.bias",
            "mid_modules.1.cross.out.weight",
            "up_modules.0.0.cross.norm.weight",
            "fusion.proj.0.weight",
            "fusion.layers.0.attn.in_proj_weight",
            "text.table",
        ],
    );
    // The condition holds the pooled vector, then the tokens the blocks attend to.
    let cond = net
        .condition(&params, &[], &low, TextRows::Tasks(&tasks), rows)
        .expect("condition");
    assert_eq!(cond.len(), rows * (8 + 2 * 8));
    // A U-Net without the context is refused.
    let plain = crate::nn::spec::Preset::Tiny.config(2, 8);
    let refused = FusedNet::new(
        &plain,
        &[],
        (to, low_dim),
        TextShape::Table { tasks: 2, dim: 8 },
        Some(&fusion),
    )
    .expect_err("no context");
    assert!(refused.to_string().contains("context"), "{refused}");
}
