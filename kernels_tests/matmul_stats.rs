//! Batch-norm statistics from the epilogue of the pointwise convolution that produces the
//! batch norm's input (`conv::conv2d_with_stats`, `batchnorm::batch_norm_activation_from_partials`)
//! on each GEMM route, against the f64 statistics of the very values the convolution stored,
//! and against the separate statistics pass. On a device of its own, whose kernel profile
//! shows the statistics kernels ran and the pass did not.
//! Tolerances: the batch-norm tests' (rel L2 1e-5 on O(1) outputs, running statistics 1e-5),
//! plus 3e-7·max |mean|/σ over the channels: the f32 mean (and the shift β − mean·scale) round
//! by ≈ 6e-8·|mean|, which is 6e-8·|mean|/σ of a normalised value, twice, times γ ≤ 1.5.

use relmobnet::ops::batchnorm::{self, reference, BatchNormMode, BatchNormParams};
use relmobnet::ops::conv::{self, Conv2dConfig};
use relmobnet::ops::elementwise::Activation;
use relmobnet::{Gpu, Tensor};

use crate::common::*;

const EPS: f64 = 1e-3;
const MOMENTUM: f32 = 0.1;

fn device() -> Gpu {
    let gpu = Gpu::new().unwrap();
    gpu.set_texels(true).expect("the test adapter reads through texel mirrors");
    gpu.set_poison_outputs(true);
    gpu
}

#[test]
fn batch_norm_from_gemm_statistics_matches_the_reference() {
    let gpu = device();
    let mut rng = rng("conv_stats");
    // (n, cin, cout, h, w, offset, kernel): per-image products (planes of 1152 and, one
    // image, 60 pixels), the vec4 planes mode (20 pixels), the planes kernel on 63 pixels
    // (a partial last tile) and on 510 (two k steps per iteration), Cout not a multiple of
    // 8 rows (12, 20, 36), and a mean far from zero.
    let cases = [
        (2usize, 12usize, 20usize, 32usize, 36usize, 0.0f64, "matmul::gemm_tiled_texels_stats"),
        (1, 8, 12, 6, 10, 0.0, "matmul::gemm_tiled_texels_stats"),
        (3, 16, 24, 4, 5, 0.0, "matmul::gemm_tiled_texels_stats"),
        (3, 9, 12, 7, 9, 0.0, "matmul::gemm_planes_texels_stats"),
        (2, 40, 36, 17, 30, 0.0, "matmul::gemm_planes_texels_stats"),
        (3, 9, 12, 7, 9, 300.0, "matmul::gemm_planes_texels_stats"),
        // 3×6 and 6×11 planes, where the plain GEMM takes the tall tile and the statistics
        // keep the wide one (src/ops/matmul/stats.rs); odd and even depths (with an
        // odd one, every other image's rows start half a texel off).
        (3, 12, 20, 3, 6, 0.0, "matmul::gemm_planes_texels_stats"),
        (2, 9, 36, 6, 11, 300.0, "matmul::gemm_planes_texels_stats"),
        (2, 10, 36, 6, 11, 300.0, "matmul::gemm_planes_texels_stats"),
        (2, 12, 20, 32, 36, 300.0, "matmul::gemm_tiled_texels_stats"),
    ];
    for (n, cin, cout, h, w, offset, kernel) in cases {
        let label = format!("conv + bn n={n} {cin}->{cout} {h}x{w} offset {offset}");
        let x: Vec<f32> = (0..n * cin * h * w).map(|_| (offset + rng.range(-1.0, 1.0)) as f32).collect();
        let xt = Tensor::from_slice(&gpu, &x, [n, cin, h, w]).unwrap();
        let wt = Tensor::from_slice(&gpu, &rng.uniform_vec(cout * cin, -0.5, 0.5), [cout, cin, 1, 1]).unwrap();
        let gamma = Tensor::from_slice(&gpu, &rng.uniform_vec(cout, 0.5, 1.5), [cout]).unwrap();
        let beta = Tensor::from_slice(&gpu, &rng.uniform_vec(cout, -0.5, 0.5), [cout]).unwrap();
        let rm0 = rng.uniform_vec(cout, -0.1, 0.1);
        let rv0 = rng.uniform_vec(cout, 0.5, 1.5);
        let running = |gpu: &Gpu| {
            (Tensor::from_slice(gpu, &rm0, [cout]).unwrap(), Tensor::from_slice(gpu, &rv0, [cout]).unwrap())
        };
        let (rm, rv) = running(&gpu);
        let mode = BatchNormMode::Train { factor: MOMENTUM, update_running: true };
        let cfg = Conv2dConfig { stride: 1, padding: 0, groups: 1 };
        gpu.profile_kernels(true).unwrap();
        let (y, partials) = conv::conv2d_with_stats(&xt, &wt, cfg).unwrap().expect("a statistics kernel applies");
        let act = Some(Activation::Hardswish);
        let z = batchnorm::batch_norm_activation_from_partials(
            &y,
            &partials,
            BatchNormParams { gamma: &gamma, beta: &beta, running_mean: &rm, running_var: &rv, eps: EPS as f32 },
            mode,
            act,
        )
        .unwrap();
        let ran: Vec<String> = gpu.profile_kernels(false).unwrap().into_iter().map(|r| r.0).collect();
        assert!(ran.iter().any(|k| k == kernel), "{label}: {kernel} did not run: {ran:?}");
        assert!(ran.iter().any(|k| k == "batchnorm::stats_merge"), "{label}: no merge: {ran:?}");
        assert!(
            !ran.iter().any(|k| k.starts_with("batchnorm::stats") && k != "batchnorm::stats_merge"),
            "{label}: {ran:?}"
        );

        // y is the plain convolution's, bit for bit (the same products in the same order).
        let yv = y.to_vec().unwrap();
        let plain = conv::conv2d(&xt, &wt, None, cfg).unwrap().to_vec().unwrap();
        assert!(yv.iter().zip(&plain).all(|(a, b)| a.to_bits() == b.to_bits()), "{label}: y is not conv2d's");

        // The statistics of the values y holds, in f64.
        let (y64, hw) = (f64s(&yv), h * w);
        let st = reference::stats(&y64, n, cout, hw);
        let m = (n * hw) as f64;
        let want_rm: Vec<f64> =
            rm0.iter().zip(&st).map(|(r, s)| (1.0 - MOMENTUM as f64) * *r as f64 + MOMENTUM as f64 * s.0).collect();
        let want_rv: Vec<f64> = rv0
            .iter()
            .zip(&st)
            .map(|(r, s)| (1.0 - MOMENTUM as f64) * *r as f64 + MOMENTUM as f64 * s.1 * m / (m - 1.0))
            .collect();
        let mean_scale = st.iter().map(|s| s.0.abs()).fold(1.0, f64::max);
        let mean_over_sd = st.iter().map(|s| s.0.abs() / s.1.sqrt()).fold(0.0, f64::max);
        let tol = 1e-5 + 3e-7 * mean_over_sd;
        assert_close(&format!("{label} running_mean"), &rm.to_vec().unwrap(), &want_rm, 1e-5, 1e-6 * mean_scale);
        assert_close(&format!("{label} running_var"), &rv.to_vec().unwrap(), &want_rv, tol, 1e-5);
        let hardswish = |v: f64| v * (v + 3.0).clamp(0.0, 6.0) / 6.0;
        let g64 = f64s(&gamma.to_vec().unwrap());
        let want: Vec<f64> = reference::normalize(&y64, &st, &g64, &f64s(&beta.to_vec().unwrap()), cout, hw, EPS)
            .into_iter()
            .map(hardswish)
            .collect();
        assert_close(&format!("{label} output"), &z.to_vec().unwrap(), &want, tol, 10.0 * tol);

        // Beside the statistics pass over y: the same result within the same tolerance.
        let (rm2, rv2) = running(&gpu);
        let z2 = batchnorm::batch_norm_activation(
            &y,
            BatchNormParams { gamma: &gamma, beta: &beta, running_mean: &rm2, running_var: &rv2, eps: EPS as f32 },
            mode,
            act,
        )
        .unwrap();
        let z2 = f64s(&z2.to_vec().unwrap());
        assert_close(&format!("{label} against the pass"), &z.to_vec().unwrap(), &z2, tol, 10.0 * tol);
    }
}

#[test]
fn gemm_statistics_apply_only_where_a_statistics_kernel_exists() {
    // Cout not a multiple of 4, a 3×3 kernel, one image whose plane is not whole vec4s, and a
    // device without texel mirrors: no statistics kernel, so the caller's plain path.
    let gpu = device();
    let cfg = Conv2dConfig { stride: 1, padding: 0, groups: 1 };
    for (n, cin, cout, h, w, k, texels) in [
        (2usize, 8usize, 7usize, 5usize, 5usize, 1usize, true),
        (2, 8, 8, 5, 5, 3, true),
        (1, 8, 8, 5, 7, 1, true),
        (2, 8, 8, 5, 7, 1, false),
    ] {
        gpu.set_texels(texels).unwrap();
        let x = Tensor::zeros(&gpu, [n, cin, h, w]).unwrap();
        let wt = Tensor::zeros(&gpu, [cout, cin, k, k]).unwrap();
        let got = conv::conv2d_with_stats(&x, &wt, cfg).unwrap();
        assert!(got.is_none(), "n={n} {cin}->{cout} {h}x{w} k={k} texels {texels}: a statistics kernel claimed it");
    }
    gpu.set_texels(true).unwrap();
    // Partial statistics describe their own output only.
    let x = Tensor::zeros(&gpu, [2, 8, 5, 7]).unwrap();
    let wt = Tensor::zeros(&gpu, [8, 8, 1, 1]).unwrap();
    let (_, partials) = conv::conv2d_with_stats(&x, &wt, cfg).unwrap().unwrap();
    let other = Tensor::zeros(&gpu, [2, 8, 7, 5]).unwrap();
    let c = Tensor::zeros(&gpu, [8]).unwrap();
    let mode = BatchNormMode::Train { factor: 0.1, update_running: true };
    let err = batchnorm::batch_norm_activation_from_partials(
        &other,
        &partials,
        BatchNormParams { gamma: &c, beta: &c, running_mean: &c, running_var: &c, eps: 1e-3 },
        mode,
        None,
    );
    assert!(err.is_err(), "partial statistics of another shape were accepted");
}
