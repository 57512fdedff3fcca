//! BatchNorm2d: training forward (batch statistics, running-statistics update with momentum
//! and the unbiased variance), evaluation forward, backward in both modes, on large
//! channels (N·H·W far beyond one workgroup) and on inputs with a large mean.
//! Tolerances: normalised outputs are O(1) and each is a few f32 operations on statistics
//! that are sums of M terms: rel L2 1e-5; gradients sum M terms: `dot_tolerance(M)`.

use relmobnet::ops::batchnorm::{self, reference, BatchNormMode, BatchNormParams, BatchNormPassKernel};
use relmobnet::ops::{elementwise, reduce};

use crate::common::*;

const EPS: f64 = 1e-3;
const MOMENTUM: f32 = 0.01;

/// One case on every kernel set: the vec4 passes where the shape allows them (with the default
/// reductions, narrow on small channels, and with wide ones), and the scalar twins.
fn run_case(n: usize, c: usize, h: usize, w: usize, offset: f64, rng: &mut relmobnet::rng::Rng) {
    for passes in [BatchNormPassKernel::Auto, BatchNormPassKernel::WideReductions, BatchNormPassKernel::Scalar] {
        run_case_with(n, c, h, w, offset, rng, passes);
    }
}

fn run_case_with(
    n: usize,
    c: usize,
    h: usize,
    w: usize,
    offset: f64,
    rng: &mut relmobnet::rng::Rng,
    passes: BatchNormPassKernel,
) {
    let hw = h * w;
    let x: Vec<f32> = (0..n * c * hw).map(|_| (offset + rng.range(-2.0, 2.0)) as f32).collect();
    let gamma = rng.uniform_vec(c, 0.5, 1.5);
    let beta = rng.uniform_vec(c, -0.5, 0.5);
    let rm0 = rng.uniform_vec(c, -0.1, 0.1);
    let rv0 = rng.uniform_vec(c, 0.5, 1.5);
    let xt = upload(&x, &[n, c, h, w]).requires_grad_leaf();
    let gt = upload(&gamma, &[c]).requires_grad_leaf();
    let bt = upload(&beta, &[c]).requires_grad_leaf();
    let (rm, rv) = (upload(&rm0, &[c]), upload(&rv0, &[c]));
    let label = format!("bn {n}x{c}x{h}x{w} offset {offset} {passes:?}");

    let mode = BatchNormMode::Train { factor: MOMENTUM, update_running: true };
    let y = batchnorm::batch_norm_with(
        &xt,
        BatchNormParams { gamma: &gt, beta: &bt, running_mean: &rm, running_var: &rv, eps: EPS as f32 },
        mode,
        None,
        passes,
    )
    .unwrap();
    let x64 = f64s(&x);
    let st = reference::stats(&x64, n, c, hw);
    let want = reference::normalize(&x64, &st, &f64s(&gamma), &f64s(&beta), c, hw, EPS);
    // With a large mean the f32 mean itself is off: every normalised value shifts by its error.
    let tol = 1e-5 + mean_rounding(offset, n * hw);
    assert_close(&format!("{label} train forward"), &y.to_vec().unwrap(), &want, tol, 10.0 * tol);
    let m = (n * hw) as f64;
    let want_rm: Vec<f64> =
        rm0.iter().zip(&st).map(|(r, s)| (1.0 - MOMENTUM as f64) * *r as f64 + MOMENTUM as f64 * s.0).collect();
    let want_rv: Vec<f64> = rv0
        .iter()
        .zip(&st)
        .map(|(r, s)| (1.0 - MOMENTUM as f64) * *r as f64 + MOMENTUM as f64 * s.1 * m / (m - 1.0))
        .collect();
    assert_close(&format!("{label} running_mean"), &rm.to_vec().unwrap(), &want_rm, 1e-5, 1e-5 * offset.max(1.0));
    assert_close(&format!("{label} running_var (unbiased)"), &rv.to_vec().unwrap(), &want_rv, 1e-5, 1e-5);

    let dy = rng.uniform_vec(x.len(), -1.0, 1.0);
    let loss = reduce::sum(&elementwise::mul(&y, &upload(&dy, &[n, c, h, w])).unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    let (dx, dgamma, dbeta) = reference::backward_train(&x64, &f64s(&dy), &f64s(&gamma), n, c, hw, EPS);
    let gtol = dot_tolerance(n * hw) + mean_rounding(offset, n * hw);
    assert_close(&format!("{label} dx"), &grads.get(&xt).unwrap().to_vec().unwrap(), &dx, 10.0 * gtol, 1e-4);
    // dγ and dβ are per-channel sums of k = n·h·w unit-scale terms (dy·x̂ and dy) that can
    // cancel to nearly zero, where a relative error means nothing: judge each against the
    // error of an f32 sum of those terms. The worst case, (k + 2)·u·Σ|terms|, grows as k and
    // at 8×3×135×240 (≈ 4 000) exceeds |dβ| itself (≈ 300), so it could not tell a zero
    // gradient. Rounding errors of a sum grow as √k (Higham & Mary, SIAM J. Sci. Comput.
    // 2019: |error| ≤ λ·√k·u·Σ|terms| with probability ≥ 1 − 2·exp(−λ²(1−u)²/2)); λ = 6 fails
    // a correct kernel with probability 3e-8 per channel. For dγ add x̂'s own forward error.
    let k = n * hw;
    let (mut abs_dgamma, mut abs_dbeta) = (vec![0.0; c], vec![0.0; c]);
    for (i, &d) in dy.iter().enumerate() {
        let ch = (i / hw) % c;
        let xhat = (x64[i] - st[ch].0) / (st[ch].1 + EPS).sqrt();
        abs_dgamma[ch] += (d as f64 * xhat).abs();
        abs_dbeta[ch] += (d as f64).abs();
    }
    let sum_err = 6.0 * (k as f64).sqrt() * f32::EPSILON as f64 / 2.0;
    let got_dgamma = grads.get(&gt).unwrap().to_vec().unwrap();
    let got_dbeta = grads.get(&bt).unwrap().to_vec().unwrap();
    let mut zero_would_fail = [false; 2];
    for ch in 0..c {
        for (which, (name, got, want, bound)) in [
            ("dgamma", got_dgamma[ch], dgamma[ch], (sum_err + 2.0 * tol) * abs_dgamma[ch] + 1e-12),
            ("dbeta", got_dbeta[ch], dbeta[ch], sum_err * abs_dbeta[ch] + 1e-12),
        ]
        .into_iter()
        .enumerate()
        {
            let err = (got as f64 - want).abs();
            assert!(
                err <= bound,
                "{label} {name}[{ch}]: got {got}, expected {want}: error {err:.3e} above the bound {bound:.3e}"
            );
            zero_would_fail[which] |= want.abs() > bound;
        }
    }
    // The bound must be able to fire: a kernel that returned zeros fails it on some channel.
    assert!(zero_would_fail == [true, true], "{label}: the dγ/dβ bounds would pass a zero gradient");

    // Evaluation mode: the running statistics, which must stay as they are.
    let before = (rm.to_vec().unwrap(), rv.to_vec().unwrap());
    let ye = batchnorm::batch_norm_with(
        &xt,
        BatchNormParams { gamma: &gt, beta: &bt, running_mean: &rm, running_var: &rv, eps: EPS as f32 },
        BatchNormMode::Eval,
        None,
        passes,
    )
    .unwrap();
    let run_stats: Vec<(f64, f64)> = before.0.iter().zip(&before.1).map(|(a, b)| (*a as f64, *b as f64)).collect();
    let want_e = reference::normalize(&x64, &run_stats, &f64s(&gamma), &f64s(&beta), c, hw, EPS);
    assert_close(&format!("{label} eval forward"), &ye.to_vec().unwrap(), &want_e, 1e-5, 1e-5 * (offset + 1.0) * 10.0);
    assert_eq!((rm.to_vec().unwrap(), rv.to_vec().unwrap()), before, "eval mode must not touch the running statistics");
    let loss = reduce::sum(&elementwise::mul(&ye, &upload(&dy, &[n, c, h, w])).unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    let dx_eval: Vec<f64> = dy
        .iter()
        .enumerate()
        .map(|(e, g)| *g as f64 * gamma[(e / hw) % c] as f64 / (run_stats[(e / hw) % c].1 + EPS).sqrt())
        .collect();
    assert_close(&format!("{label} eval dx"), &grads.get(&xt).unwrap().to_vec().unwrap(), &dx_eval, 1e-5, 1e-5);
}

#[test]
fn batchnorm_small_and_odd_sizes() {
    let mut rng = rng("batchnorm_small");
    // M = 2 would be degenerate (the outputs are ±1 whatever x, the input gradient is 0 and
    // its computed value pure rounding scaled by invstd), so the smallest case has M = 6.
    run_case(1, 1, 2, 3, 0.0, &mut rng);
    run_case(3, 7, 5, 3, 0.0, &mut rng);
    run_case(1, 72, 9, 15, 0.0, &mut rng);
    run_case(3, 120, 4, 5, 0.0, &mut rng);
    // Planes of whole vec4s at an odd channel count: the vec4 reductions; 1×72×9×15 above
    // and 8×3×17×30 take the masked ones (planes that are not whole vec4s).
    run_case(3, 7, 4, 6, 0.0, &mut rng);
    run_case(8, 3, 17, 30, 0.0, &mut rng);
    // Planes of 3 values: each thread's 8 consecutive elements span three channels.
    run_case(2, 5, 1, 3, 0.0, &mut rng);
}

#[test]
fn batchnorm_reduces_far_beyond_one_workgroup() {
    let mut rng = rng("batchnorm_large");
    run_case(8, 3, 135, 240, 0.0, &mut rng);
}

/// How far a channel's f32 mean of `values` values near `offset` (spread O(1)) can sit from
/// the exact one. Each accumulator lane (at most 8 threads × 4 components, the narrow
/// reduction's) updates its running mean about values / 32 times at magnitude |offset|, each
/// update rounding by at most half an ulp there, ≤ |offset|·2⁻²³ counted generously, and
/// independently: a walk of standard deviation |offset|·2⁻²³/√12 per step; six of its standard
/// deviations bound it (the lanes' means, merged, are averages of such walks). At 1 000 and
/// 2 046 values: 1.6e-3, where a wrong statistic is off by O(1). (The earlier offset·1e-7,
/// 1.6 ulp of 1 000, was exceeded by the 8-thread reductions' 64-update chains: 1.3e-4 seen.)
fn mean_rounding(offset: f64, values: usize) -> f64 {
    let steps = values.div_ceil(32) as f64;
    6.0 * offset.abs() * f32::EPSILON as f64 / 12f64.sqrt() * steps.sqrt()
}

#[test]
fn batchnorm_is_sound_with_a_large_mean() {
    // E[x²] − E[x]² in f32 would lose every digit of the variance here.
    let mut rng = rng("batchnorm_offset");
    run_case(2, 3, 33, 31, 1000.0, &mut rng);
    // ... and where the statistics take the vec4 paths (planes of whole vec4s; planes that
    // are not, masked).
    run_case(2, 3, 32, 31, 1000.0, &mut rng);
    run_case(4, 3, 33, 31, 1000.0, &mut rng);
}

#[test]
fn vec4_passes_give_the_scalar_passes_values_bit_for_bit() {
    // In evaluation mode the statistics are the running ones, so normalize and the input
    // gradient do the same f32 operations per value in both kernel sets: equal bits, also
    // where a plane ends inside a vec4 (HW 135, 21, 5) and with either activation.
    use relmobnet::ops::elementwise::Activation;
    let mut rng = rng("batchnorm_vec4_bits");
    for &(n, c, h, w) in &[(2, 6, 9, 15), (4, 3, 3, 7), (4, 5, 1, 5), (2, 8, 4, 6)] {
        for act in [None, Some(Activation::Relu), Some(Activation::Hardswish)] {
            let x = rng.uniform_vec(n * c * h * w, -4.0, 4.0);
            let dy = upload(&rng.uniform_vec(x.len(), -1.0, 1.0), &[n, c, h, w]);
            let gamma = upload(&rng.uniform_vec(c, 0.5, 1.5), &[c]);
            let beta = upload(&rng.uniform_vec(c, -0.5, 0.5), &[c]);
            let rm = upload(&rng.uniform_vec(c, -0.3, 0.3), &[c]);
            let rv = upload(&rng.uniform_vec(c, 0.5, 1.5), &[c]);
            let run = |passes| {
                let xt = upload(&x, &[n, c, h, w]).requires_grad_leaf();
                let y = batchnorm::batch_norm_with(
                    &xt,
                    BatchNormParams { gamma: &gamma, beta: &beta, running_mean: &rm, running_var: &rv, eps: 1e-3 },
                    BatchNormMode::Eval,
                    act,
                    passes,
                )
                .unwrap();
                let grads = reduce::sum(&elementwise::mul(&y, &dy).unwrap()).unwrap().backward().unwrap();
                (y.to_vec().unwrap(), grads.get(&xt).unwrap().to_vec().unwrap())
            };
            let (vec4, scalar) = (run(BatchNormPassKernel::Auto), run(BatchNormPassKernel::Scalar));
            let label = format!("{n}x{c}x{h}x{w} {act:?}");
            assert!(vec4.0.iter().all(|v| v.is_finite()), "{label}: a forward output was not written");
            assert_eq!(bits(&vec4.0), bits(&scalar.0), "{label}: forward");
            assert_eq!(bits(&vec4.1), bits(&scalar.1), "{label}: input gradient");
        }
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn batchnorm_reference_gradient_matches_finite_differences() {
    let mut rng = rng("batchnorm_fd");
    let (n, c, hw) = (2, 2, 3);
    let x: Vec<f64> = (0..n * c * hw).map(|_| rng.range(-1.0, 1.0)).collect();
    let gamma = vec![0.7, 1.3];
    let beta = vec![0.1, -0.2];
    let dy: Vec<f64> = (0..x.len()).map(|_| rng.range(-1.0, 1.0)).collect();
    let loss = |xv: &[f64]| {
        let st = reference::stats(xv, n, c, hw);
        reference::normalize(xv, &st, &gamma, &beta, c, hw, EPS).iter().zip(&dy).map(|(a, b)| a * b).sum::<f64>()
    };
    let (dx, _, _) = reference::backward_train(&x, &dy, &gamma, n, c, hw, EPS);
    assert_close_f64("fd bn dx", &finite_diff(loss, &x, 1e-6), &dx, 1e-6);
}

#[test]
fn batchnorm_training_needs_more_than_one_value() {
    let x = upload(&[1.0, 2.0], &[1, 2, 1, 1]);
    let p = upload(&[1.0, 1.0], &[2]);
    let e = batchnorm::batch_norm(
        &x,
        BatchNormParams { gamma: &p, beta: &p, running_mean: &p, running_var: &p, eps: 1e-3 },
        BatchNormMode::Train { factor: 0.1, update_running: false },
    )
    .unwrap_err();
    assert!(e.to_string().contains("more than 1 value"), "{e}");
}

#[test]
fn batchnorm_matches_pytorch_fixtures() {
    // Training: outputs, gradients, and the running statistics after one step
    // (momentum 0.01, unbiased variance, num_batches_tracked = 1).
    let f = Fixture::load("batchnorm_train");
    let x = f.tensor("input").requires_grad_leaf();
    let gamma = f.tensor("weight").requires_grad_leaf();
    let beta = f.tensor("bias").requires_grad_leaf();
    let (rm, rv) = (f.tensor("running_mean_before"), f.tensor("running_var_before"));
    let y = batchnorm::batch_norm(
        &x,
        BatchNormParams { gamma: &gamma, beta: &beta, running_mean: &rm, running_var: &rv, eps: 1e-3 },
        BatchNormMode::Train { factor: 0.01, update_running: true },
    )
    .unwrap();
    assert_close("bn train output", &y.to_vec().unwrap(), &f.f64("output"), 1e-5, 1e-4);
    assert_close("bn running_mean", &rm.to_vec().unwrap(), &f.f64("running_mean_after"), 1e-6, 1e-6);
    assert_close("bn running_var", &rv.to_vec().unwrap(), &f.f64("running_var_after"), 1e-6, 1e-6);
    assert_eq!(f.values("num_batches_tracked"), &[1.0]);
    let grads = reduce::sum(&elementwise::mul(&y, &f.tensor("grad_output")).unwrap()).unwrap().backward().unwrap();
    assert_close("bn train grad_input", &grads.get(&x).unwrap().to_vec().unwrap(), &f.f64("grad_input"), 1e-4, 1e-4);
    assert_close(
        "bn train grad_weight",
        &grads.get(&gamma).unwrap().to_vec().unwrap(),
        &f.f64("grad_weight"),
        1e-5,
        1e-3,
    );
    assert_close("bn train grad_bias", &grads.get(&beta).unwrap().to_vec().unwrap(), &f.f64("grad_bias"), 1e-5, 1e-3);

    let f = Fixture::load("batchnorm_eval");
    let x = f.tensor("input").requires_grad_leaf();
    let gamma = f.tensor("weight").requires_grad_leaf();
    let beta = f.tensor("bias").requires_grad_leaf();
    let (rm, rv) = (f.tensor("running_mean"), f.tensor("running_var"));
    let y = batchnorm::batch_norm(
        &x,
        BatchNormParams { gamma: &gamma, beta: &beta, running_mean: &rm, running_var: &rv, eps: 1e-3 },
        BatchNormMode::Eval,
    )
    .unwrap();
    assert_close("bn eval output", &y.to_vec().unwrap(), &f.f64("output"), 1e-5, 1e-4);
    let grads = reduce::sum(&elementwise::mul(&y, &f.tensor("grad_output")).unwrap()).unwrap().backward().unwrap();
    assert_close("bn eval grad_input", &grads.get(&x).unwrap().to_vec().unwrap(), &f.f64("grad_input"), 1e-5, 1e-4);
    assert_close(
        "bn eval grad_weight",
        &grads.get(&gamma).unwrap().to_vec().unwrap(),
        &f.f64("grad_weight"),
        1e-5,
        1e-3,
    );
}

/// Inference folds evaluation-mode batch norm into the convolution before it; the folded
/// conv-BN-activation agrees with the f64 reference of conv, then BN with the running
/// statistics, then the activation, on every conv path, and with the unfolded GPU path.
#[test]
fn inference_folds_batch_norm_into_the_convolution() {
    use relmobnet::nn::ConvBnAct;
    use relmobnet::nn::Mode;
    use relmobnet::ops::conv::{reference as conv_ref, ConvShape};
    use relmobnet::ops::elementwise::Activation;
    let mut rng = rng("batchnorm_fold");
    // (n, cin, cout, h, w, k, stride, groups): pointwise (small planes and the batched GEMM's
    // 32 × 36, both from the K-major fold), depthwise (odd sizes), dense stem.
    for &(n, cin, cout, h, w, k, stride, groups) in &[
        (2, 12, 20, 7, 9, 1, 1, 1),
        (1, 8, 12, 32, 36, 1, 1, 1),
        (3, 13, 13, 11, 10, 3, 2, 13),
        (1, 3, 7, 9, 13, 3, 2, 1),
    ] {
        let mut layer =
            ConvBnAct::new(gpu(), &mut rng, (cin, cout), k, stride, groups, Some(Activation::Hardswish)).unwrap();
        let mean = rng.uniform_vec(cout, -0.5, 0.5);
        let var = rng.uniform_vec(cout, 0.2, 2.0);
        let gamma = rng.uniform_vec(cout, 0.5, 1.5);
        let beta = rng.uniform_vec(cout, -0.5, 0.5);
        layer.bn.running_mean = upload(&mean, &[cout]);
        layer.bn.running_var = upload(&var, &[cout]);
        layer.bn.weight = upload(&gamma, &[cout]).requires_grad_leaf();
        layer.bn.bias = upload(&beta, &[cout]).requires_grad_leaf();
        let x = rng.uniform_vec(n * cin * h * w, -2.0, 2.0);
        let xt = upload(&x, &[n, cin, h, w]);
        let folded = {
            let _g = relmobnet::autograd::no_grad();
            layer.forward(&xt, Mode::Eval).unwrap()
        };
        let unfolded = layer.forward(&xt, Mode::Eval).unwrap();
        let s = ConvShape::new(&xt, &layer.conv.weight, None, layer.conv.config).unwrap();
        let conv = conv_ref::conv2d(&f64s(&x), &f64s(&layer.conv.weight.to_vec().unwrap()), None, &s);
        let plane = s.oh * s.ow;
        let want: Vec<f64> = conv
            .iter()
            .enumerate()
            .map(|(e, v)| {
                let c = (e / plane) % cout;
                let y = (v - mean[c] as f64) / (var[c] as f64 + layer.bn.eps as f64).sqrt() * gamma[c] as f64
                    + beta[c] as f64;
                relmobnet::ops::elementwise::reference::activation(y, Activation::Hardswish)
            })
            .collect();
        let label = format!("{cin}->{cout} k={k} s={stride} g={groups}");
        // The folded weights change the rounding of the conv's dot products, nothing more.
        let taps = cin / groups * k * k;
        assert_close(&format!("{label} folded"), &folded.to_vec().unwrap(), &want, dot_tolerance(taps), 1e-4);
        assert_close(&format!("{label} unfolded"), &unfolded.to_vec().unwrap(), &want, dot_tolerance(taps), 1e-4);
    }
}

/// Training-mode batch norm with the following activation fused in (forward writes act(z),
/// backward recomputes z): against the f64 references of batch norm then the activation,
/// with PyTorch's slopes at the kinks, forward and all three gradients, at odd sizes.
#[test]
fn batch_norm_with_a_fused_activation_matches_the_unfused_reference() {
    use relmobnet::ops::elementwise::{reference as act_ref, Activation};
    let mut rng = rng("batchnorm_activation");
    for (act, passes) in [Activation::Relu, Activation::Hardswish]
        .into_iter()
        .flat_map(|a| [(a, BatchNormPassKernel::Auto), (a, BatchNormPassKernel::Scalar)])
    {
        // The last two shapes take the vec4 passes under Auto (a plane ends inside a vec4 in
        // the first of them).
        for &(n, c, h, w) in &[(3, 7, 5, 3), (2, 13, 9, 11), (2, 6, 9, 15), (3, 5, 4, 6)] {
            let hw = h * w;
            // Spread so that hard-swish's ±3 kinks and ReLU's 0 are all crossed.
            let x = rng.uniform_vec(n * c * hw, -3.0, 3.0);
            let gamma = rng.uniform_vec(c, 0.5, 3.0);
            let beta = rng.uniform_vec(c, -1.0, 1.0);
            let xt = upload(&x, &[n, c, h, w]).requires_grad_leaf();
            let gt = upload(&gamma, &[c]).requires_grad_leaf();
            let bt = upload(&beta, &[c]).requires_grad_leaf();
            let (rm, rv) = (upload(&vec![0.0; c], &[c]), upload(&vec![1.0; c], &[c]));
            let mode = BatchNormMode::Train { factor: MOMENTUM, update_running: true };
            let y = batchnorm::batch_norm_with(
                &xt,
                BatchNormParams { gamma: &gt, beta: &bt, running_mean: &rm, running_var: &rv, eps: EPS as f32 },
                mode,
                Some(act),
                passes,
            )
            .unwrap();
            let x64 = f64s(&x);
            let st = reference::stats(&x64, n, c, hw);
            let z = reference::normalize(&x64, &st, &f64s(&gamma), &f64s(&beta), c, hw, EPS);
            let label = format!("bn+{act:?} {n}x{c}x{h}x{w} {passes:?}");
            let want: Vec<f64> = z.iter().map(|&v| act_ref::activation(v, act)).collect();
            // A handful of f32 operations on O(1) values: a few ulp, so 1e-5 relative L2.
            assert_close(&format!("{label} forward"), &y.to_vec().unwrap(), &want, 1e-5, 1e-4);
            let dy = rng.uniform_vec(x.len(), -1.0, 1.0);
            let loss = reduce::sum(&elementwise::mul(&y, &upload(&dy, &[n, c, h, w])).unwrap()).unwrap();
            let grads = loss.backward().unwrap();
            // The gradient reaching the batch norm: dy·act'(z) (z within f32 rounding of a
            // kink would flip a slope; uniform inputs make that a measure-zero event).
            let gz: Vec<f64> = dy.iter().zip(&z).map(|(&g, &v)| g as f64 * act_ref::activation_grad(v, act)).collect();
            let (dx, dgamma, dbeta) = reference::backward_train(&x64, &gz, &f64s(&gamma), n, c, hw, EPS);
            // The gradients are sums over a channel's N·H·W values, as in the unfused tests.
            let tol = dot_tolerance(n * hw);
            assert_close(&format!("{label} dx"), &grads.get(&xt).unwrap().to_vec().unwrap(), &dx, tol, 1e-4);
            assert_close(&format!("{label} dgamma"), &grads.get(&gt).unwrap().to_vec().unwrap(), &dgamma, tol, 1e-4);
            assert_close(&format!("{label} dbeta"), &grads.get(&bt).unwrap().to_vec().unwrap(), &dbeta, tol, 1e-4);
        }
    }
    // Only ReLU and hard-swish follow a batch norm in the model; others are refused.
    let x = upload(&[1.0, 2.0, 3.0, 4.0], &[2, 2]);
    let (one, zero) = (upload(&[1.0, 1.0], &[2]), upload(&[0.0, 0.0], &[2]));
    let mode = BatchNormMode::Train { factor: MOMENTUM, update_running: false };
    assert!(batchnorm::batch_norm_activation(
        &x,
        BatchNormParams { gamma: &one, beta: &zero, running_mean: &zero, running_var: &one, eps: 1e-3 },
        mode,
        Some(Activation::Hardsigmoid)
    )
    .is_err());
}

#[test]
fn the_k_major_fold_is_the_transposed_fold() {
    // fold_into_pointwise_kmajor writes the same values as fold_into_conv, transposed to
    // [Cin, Cout] (bit for bit: the same product per weight), and refuses a 3×3 weight.
    use relmobnet::ops::batchnorm::fold::{fold_into_conv, fold_into_pointwise_kmajor};
    let mut rng = rng("batchnorm_fold_kmajor");
    let (cout, cin) = (13, 7);
    let w = upload(&rng.uniform_vec(cout * cin, -1.0, 1.0), &[cout, cin, 1, 1]);
    let stats: Vec<relmobnet::Tensor> = [(0.5, 1.5), (-0.5, 0.5), (-0.5, 0.5), (0.2, 2.0)]
        .iter()
        .map(|&(lo, hi)| upload(&rng.uniform_vec(cout, lo, hi), &[cout]))
        .collect();
    let (g, b, m, v) = (&stats[0], &stats[1], &stats[2], &stats[3]);
    let (plain_w, plain_b) = fold_into_conv(&w, g, b, m, v, 1e-3).unwrap();
    let (kmajor_w, kmajor_b) = fold_into_pointwise_kmajor(&w, g, b, m, v, 1e-3).unwrap();
    assert_eq!(kmajor_w.dims(), &[cin, cout]);
    let (plain, kmajor) = (plain_w.to_vec().unwrap(), kmajor_w.to_vec().unwrap());
    for (co, ci) in (0..cout).flat_map(|co| (0..cin).map(move |ci| (co, ci))) {
        assert_eq!(kmajor[ci * cout + co].to_bits(), plain[co * cin + ci].to_bits(), "({co}, {ci})");
    }
    assert_eq!(kmajor_b.to_vec().unwrap(), plain_b.to_vec().unwrap());
    let w3 = upload(&vec![0.0; cout * 9], &[cout, 1, 3, 3]);
    let e = fold_into_pointwise_kmajor(&w3, g, b, m, v, 1e-3).unwrap_err().to_string();
    assert!(e.contains("[13, 1, 3, 3]"), "{e}");
}

/// The per-channel reductions run on 8 threads a channel below 8 192 values and on 64 above
/// (`BatchNormPassKernel::Auto`), and on 64 always with `WideReductions`. Which tree ran shows
/// in how dβ = Σ dy rounds on an input made for it: dy = 2²⁴ at slot 0, 1 at slot 8 and −2²⁴ at
/// slot 16 of one channel's vec4s (component 0), zero elsewhere. The 8-thread tree adds slots
/// 0, 8, 16 in one thread, in order: (2²⁴ + 1) rounds to 2²⁴ and the 1 is lost (dβ = 0). The
/// 64-thread tree gives each slot its own thread and adds 0 + 16 before 8 (dβ = 1, exact).
#[test]
fn the_reductions_run_narrow_below_the_threshold_and_wide_above_it() {
    let big = 16_777_216.0f32; // 2²⁴
    let mut rng = rng("bn_narrow");
    // dβ and dx of one channel of h×w values: the same x for every kernel set.
    let run = |(h, w): (usize, usize), x: &[f32], passes: BatchNormPassKernel| -> (Vec<u32>, Vec<u32>) {
        let x = upload(x, &[1, 1, h, w]).requires_grad_leaf();
        let gamma = upload(&[1.0], &[1]).requires_grad_leaf();
        let beta = upload(&[0.0], &[1]).requires_grad_leaf();
        let (rm, rv) = (upload(&[0.0], &[1]), upload(&[1.0], &[1]));
        let mut dy = vec![0.0f32; h * w];
        (dy[0], dy[32], dy[64]) = (big, 1.0, -big);
        let params = BatchNormParams { gamma: &gamma, beta: &beta, running_mean: &rm, running_var: &rv, eps: 1e-3 };
        let mode = BatchNormMode::Train { factor: 0.1, update_running: false };
        let y = batchnorm::batch_norm_with(&x, params, mode, None, passes).unwrap();
        let dy = upload(&dy, &[1, 1, h, w]);
        let grads = reduce::sum(&elementwise::mul(&y, &dy).unwrap()).unwrap().backward().unwrap();
        (bits(&grads.get(&beta).unwrap().to_vec().unwrap()), bits(&grads.get(&x).unwrap().to_vec().unwrap()))
    };
    // 16×16 = 256 values: narrow by default.
    let x = rng.uniform_vec(256, -1.0, 1.0);
    assert_eq!(run((16, 16), &x, BatchNormPassKernel::Auto).0, bits(&[0.0]), "the 8-thread tree");
    assert_eq!(run((16, 16), &x, BatchNormPassKernel::WideReductions).0, bits(&[1.0]), "the 64-thread tree");
    // 64×128 = 8 192 values: wide by default, the same bits as the wide variant's.
    let x = rng.uniform_vec(8192, -1.0, 1.0);
    let auto = run((64, 128), &x, BatchNormPassKernel::Auto);
    assert_eq!(auto.0, bits(&[1.0]), "the 64-thread tree at the threshold");
    assert_eq!(
        auto,
        run((64, 128), &x, BatchNormPassKernel::WideReductions),
        "above the threshold the default is the wide tree"
    );
}
