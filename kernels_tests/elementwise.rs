//! Elementwise kernels: activations (forward, backward at and between the kinks), add, mul,
//! scale, fill, in-place accumulate. Tolerances: each output is one or two f32 operations
//! on f32 inputs, so it is within a few ulp (≈1e-7 relative); we allow rel L2 1e-6 and
//! max abs 1e-5 on values of magnitude ≤ 6.

use relmobnet::autograd::Grads;
use relmobnet::ops::elementwise::{self, reference, Activation, Launch};
use relmobnet::ops::reduce;

use crate::common::*;

const SIZES: &[usize] = &[1, 3, 63, 64, 65, 257, 4099];
const ACTS: [Activation; 3] = [Activation::Relu, Activation::Hardswish, Activation::Hardsigmoid];

/// Random values in [-5, 5] with the kinks (-3, 0, 3) placed at fixed positions.
fn inputs_with_kinks(rng: &mut relmobnet::rng::Rng, n: usize) -> Vec<f32> {
    let mut x = rng.uniform_vec(n, -5.0, 5.0);
    for (i, k) in [-3.0f32, 0.0, 3.0].iter().enumerate() {
        if i < n {
            x[(i * 7) % n] = *k;
        }
    }
    x
}

#[test]
fn activations_forward_match_reference() {
    let mut rng = rng("activations_forward");
    for &n in SIZES {
        let x = inputs_with_kinks(&mut rng, n);
        let xt = upload(&x, &[n]);
        for act in ACTS {
            for per_thread in [1, 4] {
                let y = elementwise::activation_with(&xt, act, Launch { per_thread }).unwrap().to_vec().unwrap();
                let want: Vec<f64> = x.iter().map(|&v| reference::activation(v as f64, act)).collect();
                assert_close(&format!("{act:?} n={n} per_thread={per_thread}"), &y, &want, 1e-6, 1e-5);
            }
        }
    }
}

#[test]
fn activations_backward_match_pytorch_gradients_including_kinks() {
    let mut rng = rng("activations_backward");
    for &n in SIZES {
        let x = inputs_with_kinks(&mut rng, n);
        let gy = rng.uniform_vec(n, -2.0, 2.0);
        let start = rng.uniform_vec(n, -1.0, 1.0);
        let (xt, gyt) = (upload(&x, &[n]), upload(&gy, &[n]));
        for act in ACTS {
            let grad: Vec<f64> =
                x.iter().zip(&gy).map(|(&v, &g)| g as f64 * reference::activation_grad(v as f64, act)).collect();
            for per_thread in [1, 4] {
                let gx =
                    elementwise::activation_backward(&xt, &gyt, act, None, Launch { per_thread }).unwrap().unwrap();
                assert_close(&format!("{act:?}' n={n}"), &gx.to_vec().unwrap(), &grad, 1e-6, 1e-5);
                // Accumulating path: starts from known values, adds the gradient.
                let acc = upload(&start, &[n]);
                assert!(elementwise::activation_backward(&xt, &gyt, act, Some(&acc), Launch { per_thread })
                    .unwrap()
                    .is_none());
                let want: Vec<f64> = grad.iter().zip(&start).map(|(g, s)| g + *s as f64).collect();
                assert_close(&format!("{act:?}' accumulate n={n}"), &acc.to_vec().unwrap(), &want, 1e-6, 1e-5);
            }
        }
    }
}

#[test]
fn activation_reference_gradients_match_finite_differences() {
    // Away from the kinks the reference derivative must equal the slope of the reference.
    let mut rng = rng("activation_fd");
    for act in ACTS {
        for _ in 0..200 {
            let mut x = rng.range(-5.0, 5.0);
            if [-3.0f64, 0.0, 3.0].iter().any(|k| (x - k).abs() < 1e-3) {
                x += 0.01;
            }
            let fd = (reference::activation(x + 1e-6, act) - reference::activation(x - 1e-6, act)) / 2e-6;
            let an = reference::activation_grad(x, act);
            assert!((fd - an).abs() < 1e-6, "{act:?} at {x}: finite difference {fd} vs analytic {an}");
        }
    }
}

#[test]
fn activation_autograd_uses_the_backward_kernel() {
    let mut rng = rng("activation_autograd");
    let n = 131;
    let x = inputs_with_kinks(&mut rng, n);
    for act in ACTS {
        let xt = upload(&x, &[n]).requires_grad_leaf();
        let loss = reduce::sum(&elementwise::activation(&xt, act).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let want: Vec<f64> = x.iter().map(|&v| reference::activation_grad(v as f64, act)).collect();
        assert_close(&format!("d sum({act:?}) / dx"), &grads.get(&xt).unwrap().to_vec().unwrap(), &want, 1e-6, 1e-6);
    }
}

#[test]
fn add_mul_scale_forward_and_backward() {
    let mut rng = rng("add_mul_scale");
    for &n in SIZES {
        let a = rng.uniform_vec(n, -3.0, 3.0);
        let b = rng.uniform_vec(n, -3.0, 3.0);
        let at = upload(&a, &[n]).requires_grad_leaf();
        let bt = upload(&b, &[n]).requires_grad_leaf();
        let sum = elementwise::add(&at, &bt).unwrap();
        let prod = elementwise::mul(&at, &bt).unwrap();
        let scaled = elementwise::scale(&at, -2.5).unwrap();
        let (a64, b64) = (f64s(&a), f64s(&b));
        assert_close(
            "add",
            &sum.to_vec().unwrap(),
            &a64.iter().zip(&b64).map(|(x, y)| x + y).collect::<Vec<_>>(),
            1e-6,
            1e-5,
        );
        assert_close(
            "mul",
            &prod.to_vec().unwrap(),
            &a64.iter().zip(&b64).map(|(x, y)| x * y).collect::<Vec<_>>(),
            1e-6,
            1e-5,
        );
        assert_close("scale", &scaled.to_vec().unwrap(), &a64.iter().map(|x| -2.5 * x).collect::<Vec<_>>(), 1e-6, 1e-5);

        // loss = Σ (a + b) + Σ a·b + Σ (-2.5 a): da = 1 + b - 2.5, db = 1 + a.
        let total = elementwise::add(
            &elementwise::add(&reduce::sum(&sum).unwrap(), &reduce::sum(&prod).unwrap()).unwrap(),
            &reduce::sum(&scaled).unwrap(),
        )
        .unwrap();
        let grads: Grads = total.backward().unwrap();
        let da: Vec<f64> = b64.iter().map(|y| 1.0 + y - 2.5).collect();
        let db: Vec<f64> = a64.iter().map(|x| 1.0 + x).collect();
        // Each gradient is a sum of O(1) contributions that may cancel to near zero, so only
        // the absolute error is meaningful: a few ulp of terms of magnitude ≤ 4.
        assert_close("d/da", &grads.get(&at).unwrap().to_vec().unwrap(), &da, f64::INFINITY, 2e-6);
        assert_close("d/db", &grads.get(&bt).unwrap().to_vec().unwrap(), &db, f64::INFINITY, 2e-6);
    }
}

#[test]
fn add_kernels_write_the_exact_sum_into_poisoned_outputs() {
    // The scalar kernel and add4 (four values per access, sizes that are multiples of 4) on
    // NaN-poisoned outputs: an f32 addition is correctly rounded, so each output must be the
    // CPU's f32 sum bit for bit (tolerance none).
    let mut rng = rng("add_kernels");
    for &n in &[1usize, 63, 64, 260, 4099, 65536] {
        let (a, b) = (rng.uniform_vec(n, -3.0, 3.0), rng.uniform_vec(n, -3.0, 3.0));
        let (at, bt) = (upload(&a, &[n]), upload(&b, &[n]));
        let want: Vec<u32> = a.iter().zip(&b).map(|(&x, &y)| (x + y).to_bits()).collect();
        for vec4 in [false, true] {
            let out = relmobnet::Tensor::full(gpu(), [n], f32::NAN).unwrap();
            elementwise::add_into(&at, &bt, &out, vec4).unwrap();
            let got: Vec<u32> = out.to_vec().unwrap().iter().map(|v| v.to_bits()).collect();
            let wrong = got.iter().zip(&want).position(|(g, w)| g != w);
            assert!(wrong.is_none(), "add n={n} vec4={vec4}: element {wrong:?} is not the f32 sum");
        }
    }
}

#[test]
fn fill_and_add_assign() {
    let mut rng = rng("fill_add_assign");
    for &n in SIZES {
        let t = relmobnet::Tensor::full(gpu(), [n], 1.25).unwrap();
        assert_close("fill", &t.to_vec().unwrap(), &vec![1.25; n], 0.0, 0.0);
        let src = rng.uniform_vec(n, -1.0, 1.0);
        elementwise::axpy_assign(&t, &upload(&src, &[n]), 2.0).unwrap();
        let want: Vec<f64> = src.iter().map(|s| 1.25 + 2.0 * *s as f64).collect();
        assert_close("axpy_assign", &t.to_vec().unwrap(), &want, 1e-6, 1e-6);
    }
}

#[test]
fn shape_mismatch_names_both_shapes() {
    let a = upload(&[1.0; 6], &[2, 3]);
    let b = upload(&[1.0; 6], &[3, 2]);
    let e = elementwise::add(&a, &b).unwrap_err().to_string();
    assert!(e.contains("[2, 3]") && e.contains("[3, 2]"), "{e}");
}

#[test]
fn fma_peak_kernel_writes_every_thread() {
    // Its arithmetic is irrelevant; it must run and write one finite value per thread.
    let out = relmobnet::Tensor::full(gpu(), [131], f32::NAN).unwrap();
    relmobnet::ops::peak::fma_peak(&out, 131, 10).unwrap();
    assert!(out.to_vec().unwrap().iter().all(|v| v.is_finite()));
}

#[test]
fn activations_match_pytorch_fixtures_including_kinks() {
    for act in ACTS {
        let f = crate::common::Fixture::load(&format!("activation_{}", act.name()));
        let x = f.tensor("input").requires_grad_leaf();
        assert!(
            f.values("input").contains(&-3.0) && f.values("input").contains(&3.0) && f.values("input").contains(&0.0)
        );
        let y = elementwise::activation(&x, act).unwrap();
        assert_close(&format!("{act:?} vs PyTorch"), &y.to_vec().unwrap(), &f.f64("output"), 1e-6, 1e-6);
        let grads = reduce::sum(&elementwise::mul(&y, &f.tensor("grad_output")).unwrap()).unwrap().backward().unwrap();
        assert_close(
            &format!("{act:?}' vs PyTorch"),
            &grads.get(&x).unwrap().to_vec().unwrap(),
            &f.f64("grad_input"),
            1e-6,
            1e-6,
        );
    }
}
