//! The fusion's backward pass against central differences of its forward pass.

use super::*;
use dpdata_schemas::rng::Rng;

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
    })
    .expect("fusion");
    let mut rng = Rng::new(3);
    let params = uniform(&mut rng, fusion.layout().total());
    let rows = 3;
    let inputs = [5, 3, 4].map(|w| uniform(&mut rng, rows * w)).to_vec();
    (fusion, params, inputs)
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
        ..FusionConfig::new(vec![4])
    };
    assert!(Fusion::new(&bad)
        .expect_err("3 heads do not divide 256")
        .to_string()
        .contains("divide"));
}
