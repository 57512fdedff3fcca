//! AdaptiveAvgPool2d with PyTorch's (possibly overlapping) bins, forward and backward.
//! Tolerance: a mean of at most H·W f32 values: rel L2 1e-6.

use relmobnet::ops::pool::{self, reference};
use relmobnet::ops::{elementwise, reduce};

use crate::common::*;

/// Gradient of Σ dy ∘ pool(x): each bin spreads dy / area over its inputs.
fn pool_backward(dy: &[f64], planes: usize, h: usize, w: usize, oh: usize, ow: usize) -> Vec<f64> {
    let mut dx = vec![0.0; planes * h * w];
    for p in 0..planes {
        for oy in 0..oh {
            let (y0, y1) = (oy * h / oh, ((oy + 1) * h).div_ceil(oh));
            for ox in 0..ow {
                let (x0, x1) = (ox * w / ow, ((ox + 1) * w).div_ceil(ow));
                let share = dy[(p * oh + oy) * ow + ox] / ((y1 - y0) * (x1 - x0)) as f64;
                for iy in y0..y1 {
                    for ix in x0..x1 {
                        dx[(p * h + iy) * w + ix] += share;
                    }
                }
            }
        }
    }
    dx
}

#[test]
fn adaptive_avg_pool_forward_and_backward() {
    let mut rng = rng("pool");
    for &(n, c, h, w, oh, ow) in &[
        (1, 1, 1, 1, 1, 1),
        (2, 3, 7, 11, 1, 1),
        (2, 3, 7, 11, 3, 5),
        (1, 7, 4, 4, 5, 3),
        (3, 120, 9, 15, 1, 1),
        (1, 2, 10, 13, 4, 6),
    ] {
        let x = rng.uniform_vec(n * c * h * w, -1.0, 1.0);
        let xt = upload(&x, &[n, c, h, w]).requires_grad_leaf();
        let y = pool::adaptive_avg_pool2d(&xt, oh, ow).unwrap();
        assert_eq!(y.dims(), &[n, c, oh, ow]);
        let want = reference::adaptive_avg_pool2d(&f64s(&x), n * c, h, w, oh, ow);
        let label = format!("pool {n}x{c}x{h}x{w} -> {oh}x{ow}");
        assert_close(&label, &y.to_vec().unwrap(), &want, 1e-6, 1e-6);
        let dy = rng.uniform_vec(y.numel(), -1.0, 1.0);
        let loss = reduce::sum(&elementwise::mul(&y, &upload(&dy, y.dims())).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let dx = pool_backward(&f64s(&dy), n * c, h, w, oh, ow);
        assert_close(&format!("{label} backward"), &grads.get(&xt).unwrap().to_vec().unwrap(), &dx, 1e-6, 1e-6);
        // The analytic backward agrees with finite differences of the reference.
        if x.len() <= 200 {
            let dy64 = f64s(&dy);
            let f = |v: &[f64]| {
                reference::adaptive_avg_pool2d(v, n * c, h, w, oh, ow)
                    .iter()
                    .zip(&dy64)
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
            };
            assert_close_f64("fd pool", &finite_diff(f, &f64s(&x), 1e-6), &dx, 1e-7);
        }
    }
}

#[test]
fn adaptive_avg_pool_matches_pytorch_fixtures() {
    for (name, oh, ow) in [("adaptive_avg_pool_1", 1, 1), ("adaptive_avg_pool_3x5", 3, 5)] {
        let f = Fixture::load(name);
        let x = f.tensor("input").requires_grad_leaf();
        let y = pool::adaptive_avg_pool2d(&x, oh, ow).unwrap();
        assert_close(name, &y.to_vec().unwrap(), &f.f64("output"), 1e-6, 1e-6);
        let grads = reduce::sum(&elementwise::mul(&y, &f.tensor("grad_output")).unwrap()).unwrap().backward().unwrap();
        assert_close(
            &format!("{name} grad_input"),
            &grads.get(&x).unwrap().to_vec().unwrap(),
            &f.f64("grad_input"),
            1e-6,
            1e-6,
        );
    }
}

#[test]
fn global_pool_backward_kernels_match_reference() {
    use relmobnet::ops::pool::{global_pool_backward_with, PoolBackwardKernel};
    let mut rng = rng("pool_global_backward");
    // HW 135 and 35: planes end inside vec4s; 4×6: whole vec4s; 3×7 with N·C·HW = 42: no
    // vec4 path (Global4 falls back to Global).
    for &(n, c, h, w) in &[(3, 120, 9, 15), (2, 6, 5, 7), (2, 8, 4, 6), (1, 2, 3, 7)] {
        let dy = rng.uniform_vec(n * c, -1.0, 1.0);
        let want = pool_backward(&f64s(&dy), n * c, h, w, 1, 1);
        for kernel in [PoolBackwardKernel::General, PoolBackwardKernel::Global, PoolBackwardKernel::Global4] {
            let dx = global_pool_backward_with(&upload(&dy, &[n, c, 1, 1]), [n, c, h, w], kernel).unwrap();
            // One multiply by 1/HW per value: exact up to that rounding.
            assert_close(&format!("{n}x{c}x{h}x{w} {kernel:?}"), &dx.to_vec().unwrap(), &want, 1e-6, 1e-6);
        }
    }
    // Into an existing gradient (x also feeds a second term): dx = dy/HW + 3.
    let (n, c, h, w) = (2, 6, 5, 7);
    let xt = upload(&rng.uniform_vec(n * c * h * w, -1.0, 1.0), &[n, c, h, w]).requires_grad_leaf();
    let dy = rng.uniform_vec(n * c, -1.0, 1.0);
    let pooled = pool::adaptive_avg_pool2d(&xt, 1, 1).unwrap();
    let first = reduce::sum(&elementwise::mul(&pooled, &upload(&dy, &[n, c, 1, 1])).unwrap()).unwrap();
    let second = reduce::sum(&elementwise::scale(&xt, 3.0).unwrap()).unwrap();
    let grads = elementwise::add(&first, &second).unwrap().backward().unwrap();
    let want: Vec<f64> = pool_backward(&f64s(&dy), n * c, h, w, 1, 1).iter().map(|v| v + 3.0).collect();
    assert_close("accumulated pool backward", &grads.get(&xt).unwrap().to_vec().unwrap(), &want, 1e-6, 1e-6);
}
