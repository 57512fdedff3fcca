//! The style network's ops against f64 references on fresh random inputs at odd sizes
//! (outputs NaN-poisoned by the test GPU) and against PyTorch (fixtures from
//! tools/make_style_fixtures.py): instance norm with its fused ReLU / residual, reflection
//! padding, nearest upsampling, transposed convolution. Tolerances:
//! - padding and upsampling copy values: exact (max abs 0).
//! - instance norm: the mean and variance are f32 sums of up to 13 000 values whose offset
//!   (up to ±50) is large against their spread, so the mean carries ~1e-7 relative error,
//!   ~5e-6 absolute, i.e. ~1e-5 in normalised units: rel L2 2e-5, max abs 1e-4, both
//!   growing with the plane's conditioning (|offset| + 1)/σ where that is large (a 3-value
//!   plane can have a small σ; see the test).
//! - transposed convolution (gather and im2col + GEMM): sums of Cin·k² f32 products
//!   (dot_tolerance; the GEMM's extra products are exact zeros).

use relmobnet::autograd;
use relmobnet::ops::conv::transpose::{self as conv_transpose, ConvTranspose2dConfig, TransposedConvKernel};
use relmobnet::ops::instance_norm::{self, Epilogue};
use relmobnet::ops::resample;

use crate::common::*;

#[test]
fn instance_norm_with_relu_and_residual_matches_reference() {
    let mut rng = rng("instance_norm");
    for &(n, c, h, w, relu, residual) in &[
        (1, 1, 1, 3, false, false),
        (2, 3, 7, 11, true, false),
        (1, 5, 13, 17, false, true),
        (3, 2, 97, 131, true, false),
        (1, 4, 16, 16, true, true),
    ] {
        let numel = n * c * h * w;
        let offset = rng.range(-50.0, 50.0);
        let x = rng.uniform_vec(numel, offset - 1.0, offset + 1.0);
        let gamma = rng.uniform_vec(c, 0.5, 1.5);
        let beta = rng.uniform_vec(c, -0.5, 0.5);
        let r = rng.uniform_vec(numel, -1.0, 1.0);
        let rt = upload(&r, &[n, c, h, w]);
        let epilogue = Epilogue { relu, residual: residual.then_some(&rt) };
        let y = instance_norm::instance_norm(
            &upload(&x, &[n, c, h, w]),
            &upload(&gamma, &[c]),
            &upload(&beta, &[c]),
            instance_norm::EPS,
            epilogue,
        )
        .unwrap();
        let want = instance_norm::reference::instance_norm(
            &f64s(&x),
            &f64s(&gamma),
            &f64s(&beta),
            h * w,
            instance_norm::EPS as f64,
            relu,
            residual.then_some(f64s(&r)).as_deref(),
        );
        let label = format!("instance_norm {n}x{c}x{h}x{w} relu={relu} residual={residual}");
        // The plane's f32 mean is off by ≈ u·(|offset| + 1) (u = 2⁻²⁴) and normalising
        // divides that by σ, so x̂'s error grows with cond = (|offset| + 1)/σ: the limit is
        // 6u·cond where that exceeds the fixed 2e-5 (cond > 56). Planes of many values have
        // σ ≈ 0.58 (cond ≤ 90); the 3-value plane can have a small σ (a seed with cond 222
        // measured 3.0e-5 = 2.3u·cond, against the fixed 2e-5).
        let cond = (offset.abs() + 1.0) / min_plane_std(&x, h * w);
        let rel = 2e-5f64.max(6.0 * 2f64.powi(-24) * cond);
        assert_close(&label, &y.to_vec().unwrap(), &want, rel, 1e-4f64.max(3.0 * rel));
    }
}

/// The smallest standard deviation (biased, as instance norm's) over the planes of `x`.
fn min_plane_std(x: &[f32], plane: usize) -> f64 {
    x.chunks(plane)
        .map(|p| {
            let mean = p.iter().map(|&v| v as f64).sum::<f64>() / p.len() as f64;
            (p.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / p.len() as f64).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn reflection_pad_and_nearest_upsample_copy_the_right_values() {
    let mut rng = rng("resample");
    for &(n, c, h, w, pad) in &[(1, 1, 2, 2, 1), (2, 3, 5, 7, 4), (1, 2, 9, 4, 3), (1, 32, 17, 23, 4)] {
        let x = rng.uniform_vec(n * c * h * w, -1.0, 1.0);
        let y = resample::reflection_pad2d(&upload(&x, &[n, c, h, w]), pad).unwrap();
        assert_eq!(y.dims(), &[n, c, h + 2 * pad, w + 2 * pad]);
        let want = resample::reference::reflection_pad2d(&f64s(&x), n * c, h, w, pad);
        assert_close(&format!("reflection pad {n}x{c}x{h}x{w} p{pad}"), &y.to_vec().unwrap(), &want, 0.0, 0.0);
    }
    for &(n, c, h, w, scale) in &[(1, 1, 1, 1, 1), (2, 3, 5, 7, 2), (1, 4, 3, 9, 3)] {
        let x = rng.uniform_vec(n * c * h * w, -1.0, 1.0);
        let y = resample::upsample_nearest2d(&upload(&x, &[n, c, h, w]), scale).unwrap();
        assert_eq!(y.dims(), &[n, c, h * scale, w * scale]);
        let want = resample::reference::upsample_nearest2d(&f64s(&x), n * c, h, w, scale);
        assert_close(&format!("upsample {n}x{c}x{h}x{w} x{scale}"), &y.to_vec().unwrap(), &want, 0.0, 0.0);
    }
}

#[test]
fn reflection_pad_refuses_padding_as_large_as_the_input() {
    let x = upload(&[0.0; 12], &[1, 1, 3, 4]);
    let err = resample::reflection_pad2d(&x, 3).unwrap_err().to_string();
    assert!(err.contains("padding 3") && err.contains("[1, 1, 3, 4]"), "{err}");
}

#[test]
fn conv_transpose_matches_the_scatter_reference() {
    let mut rng = rng("conv_transpose");
    // (n, cin, h, w, cout, k, stride, padding, output_padding, bias)
    for &(n, cin, h, w, cout, k, s, p, op, bias) in &[
        (1, 1, 1, 1, 1, 1, 1, 0, 0, false),
        (2, 5, 7, 9, 3, 3, 2, 1, 1, true),
        (1, 4, 6, 5, 7, 4, 3, 2, 2, true),
        (1, 3, 5, 8, 2, 3, 1, 1, 0, false),
        (1, 16, 9, 13, 8, 3, 2, 1, 1, true),
    ] {
        let cfg = ConvTranspose2dConfig { stride: s, padding: p, output_padding: op };
        let x = rng.uniform_vec(n * cin * h * w, -1.0, 1.0);
        let wt = rng.uniform_vec(cin * cout * k * k, -1.0, 1.0);
        let b = rng.uniform_vec(cout, -1.0, 1.0);
        let bt = upload(&b, &[cout]);
        let (want, oh, ow) = conv_transpose::reference::conv_transpose2d(
            &f64s(&x),
            &f64s(&wt),
            bias.then_some(f64s(&b)).as_deref(),
            (n, cin, h, w),
            cout,
            k,
            cfg,
        );
        let (xt, wtt) = (upload(&x, &[n, cin, h, w]), upload(&wt, &[cin, cout, k, k]));
        for v in [TransposedConvKernel::Gather, TransposedConvKernel::Im2colGemm] {
            let y = conv_transpose::conv_transpose2d_with(&xt, &wtt, bias.then_some(&bt), cfg, v).unwrap();
            assert_eq!(y.dims(), &[n, cout, oh, ow]);
            let label = format!("conv_transpose {v:?} {n}x{cin}x{h}x{w} -> {cout} k{k} s{s} p{p} op{op} bias={bias}");
            assert_close(&label, &y.to_vec().unwrap(), &want, dot_tolerance(cin * k * k), 1e-4);
        }
    }
}

#[test]
fn conv_transpose_checks_its_arguments() {
    let x = upload(&[0.0; 2 * 9], &[1, 2, 3, 3]);
    let w = upload(&[0.0; 2 * 4 * 9], &[2, 4, 3, 3]);
    let bad_op = ConvTranspose2dConfig { stride: 2, padding: 1, output_padding: 2 };
    let err = conv_transpose::conv_transpose2d(&x, &w, None, bad_op).unwrap_err().to_string();
    assert!(err.contains("output_padding 2"), "{err}");
    let wrong_w = upload(&[0.0; 3 * 4 * 9], &[3, 4, 3, 3]);
    let ok = ConvTranspose2dConfig { stride: 2, padding: 1, output_padding: 1 };
    let err = conv_transpose::conv_transpose2d(&x, &wrong_w, None, ok).unwrap_err().to_string();
    assert!(err.contains("[3, 4, 3, 3]") && err.contains("[1, 2, 3, 3]"), "{err}");
}

#[test]
fn inference_only_ops_refuse_tensors_that_require_gradients() {
    let x = upload(&[1.0, 2.0, 3.0, 4.0], &[1, 1, 2, 2]).requires_grad_leaf();
    let g = upload(&[1.0], &[1]);
    let b = upload(&[0.0], &[1]);
    let err = instance_norm::instance_norm(&x, &g, &b, 1e-5, Epilogue::default()).unwrap_err().to_string();
    assert!(err.contains("instance_norm has no backward"), "{err}");
    assert!(resample::upsample_nearest2d(&x, 2).is_err());
    let _guard = autograd::no_grad();
    let y = instance_norm::instance_norm(&x, &g, &b, 1e-5, Epilogue::default()).unwrap();
    assert_eq!(y.dims(), &[1, 1, 2, 2]);
}

#[test]
fn style_ops_match_pytorch_fixtures() {
    let f = Fixture::load("style_ops");
    let y = instance_norm::instance_norm(
        &f.tensor("in.input"),
        &f.tensor("in.weight"),
        &f.tensor("in.bias"),
        instance_norm::EPS,
        Epilogue::default(),
    )
    .unwrap();
    assert_close("InstanceNorm2d", &y.to_vec().unwrap(), &f.f64("in.output"), 2e-5, 1e-4);
    let y = resample::reflection_pad2d(&f.tensor("pad.input"), 3).unwrap();
    assert_eq!(y.dims(), f.shape("pad.output"));
    assert_close("ReflectionPad2d(3)", &y.to_vec().unwrap(), &f.f64("pad.output"), 0.0, 0.0);
    for s in [2, 3] {
        let y = resample::upsample_nearest2d(&f.tensor("up.input"), s).unwrap();
        let key = format!("up.output{s}");
        assert_eq!(y.dims(), f.shape(&key));
        assert_close(&format!("interpolate nearest x{s}"), &y.to_vec().unwrap(), &f.f64(&key), 0.0, 0.0);
    }
    for (tag, cfg) in [
        ("ct1", ConvTranspose2dConfig { stride: 2, padding: 1, output_padding: 1 }),
        ("ct2", ConvTranspose2dConfig { stride: 3, padding: 2, output_padding: 2 }),
    ] {
        let bias = f.has(&format!("{tag}.bias")).then(|| f.tensor(&format!("{tag}.bias")));
        let w = f.tensor(&format!("{tag}.weight"));
        let y = conv_transpose::conv_transpose2d(&f.tensor(&format!("{tag}.input")), &w, bias.as_ref(), cfg).unwrap();
        let key = format!("{tag}.output");
        assert_eq!(y.dims(), f.shape(&key), "{tag}");
        let k = w.dims()[0] * w.dims()[2] * w.dims()[3];
        assert_close(&format!("ConvTranspose2d {tag}"), &y.to_vec().unwrap(), &f.f64(&key), dot_tolerance(k), 1e-4);
    }
}
