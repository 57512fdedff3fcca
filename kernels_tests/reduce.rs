//! Sum and mean, over everything and over one axis, single- and multi-pass, with backward.
//! Inputs are in [0, 1) so sums do not cancel; a sum of n f32 terms in a fixed-order tree
//! carries a relative error of about log2(n)·2⁻²⁴, so rel L2 1e-6 is a safe limit.

use relmobnet::ops::reduce::{self, reference};

use crate::common::*;

#[test]
fn sum_and_mean_of_all_elements() {
    let mut rng = rng("sum_all");
    for &n in &[1usize, 63, 64, 65, 255, 257, 4096, 4097, 300_001] {
        let x = rng.uniform_vec(n, 0.0, 1.0);
        let xt = upload(&x, &[n]);
        let s: f64 = x.iter().map(|&v| v as f64).sum();
        assert_close(
            &format!("sum n={n}"),
            &reduce::sum(&xt).unwrap().to_vec().unwrap(),
            &[s],
            1e-6,
            1e-6 * s.max(1.0),
        );
        assert_close(
            &format!("mean n={n}"),
            &reduce::mean(&xt).unwrap().to_vec().unwrap(),
            &[s / n as f64],
            1e-6,
            1e-6,
        );
    }
}

#[test]
fn sum_over_one_axis() {
    let mut rng = rng("sum_axis");
    for &(outer, red, inner) in
        &[(1usize, 1usize, 1usize), (3, 7, 5), (2, 300, 3), (5, 9000, 1), (1, 16, 1920), (7, 5000, 2)]
    {
        let x = rng.uniform_vec(outer * red * inner, 0.0, 1.0);
        let xt = upload(&x, &[outer, red, inner]);
        let want = reference::sum_axis(&f64s(&x), outer, red, inner);
        let got = reduce::sum_axis(&xt, 1).unwrap();
        assert_eq!(got.dims(), &[outer, inner]);
        assert_close(
            &format!("sum_axis {outer}x{red}x{inner}"),
            &got.to_vec().unwrap(),
            &want,
            1e-6,
            1e-6 * red as f64,
        );
        let mean = reduce::mean_axis(&xt, 1).unwrap().to_vec().unwrap();
        let want_mean: Vec<f64> = want.iter().map(|v| v / red as f64).collect();
        assert_close("mean_axis", &mean, &want_mean, 1e-6, 1e-6);
    }
}

#[test]
fn reduction_backward_broadcasts_the_gradient() {
    let mut rng = rng("sum_backward");
    let (outer, red, inner) = (3usize, 70usize, 5usize);
    let x = rng.uniform_vec(outer * red * inner, 0.0, 1.0);
    let w = rng.uniform_vec(outer * inner, -1.0, 1.0);
    let xt = upload(&x, &[outer, red, inner]).requires_grad_leaf();
    // loss = Σ w ∘ mean_axis(x, 1): dx[q, r, i] = w[q, i] / red.
    let m = reduce::mean_axis(&xt, 1).unwrap();
    let loss = reduce::sum(&relmobnet::ops::elementwise::mul(&m, &upload(&w, &[outer, inner])).unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    let mut want = Vec::new();
    for q in 0..outer {
        for _ in 0..red {
            for i in 0..inner {
                want.push(w[q * inner + i] as f64 / red as f64);
            }
        }
    }
    assert_close("d mean_axis", &grads.get(&xt).unwrap().to_vec().unwrap(), &want, 1e-6, 1e-7);
}

#[test]
fn reductions_are_deterministic() {
    let mut rng = rng("sum_deterministic");
    let x = rng.uniform_vec(123_457, -1.0, 1.0);
    let xt = upload(&x, &[123_457]);
    let first = reduce::sum(&xt).unwrap().to_vec().unwrap();
    for _ in 0..3 {
        assert_eq!(reduce::sum(&xt).unwrap().to_vec().unwrap(), first, "same input, same bits");
    }
}
