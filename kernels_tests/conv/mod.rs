//! conv2d on all three paths (pointwise GEMM, depthwise, dense), forward and every backward,
//! against the f64 reference; the direct and tiled forward variants; accumulate paths;
//! finite differences of the reference. Tolerance: `dot_tolerance(K)` with K the number of
//! products in one output (Cin/groups·k² for y and dx, N·OH·OW for dw).

mod dense;

use relmobnet::ops::conv::{self, reference, Conv2dConfig, ConvPath, ConvShape};
use relmobnet::ops::conv::{dense as conv_dense, depthwise as conv_depthwise};
use relmobnet::ops::elementwise::{Activation, FusedActivation};
use relmobnet::ops::variants::{self, DenseConvKernel};
use relmobnet::ops::{elementwise, reduce};
use relmobnet::Tensor;

use crate::common::*;

struct Case {
    n: usize,
    cin: usize,
    cout: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
    groups: usize,
    bias: bool,
}

fn check(case: &Case, rng: &mut relmobnet::rng::Rng) {
    let Case { n, cin, cout, h, w, k, stride, pad, groups, bias } = *case;
    let cfg = Conv2dConfig { stride, padding: pad, groups };
    let x = rng.uniform_vec(n * cin * h * w, -1.0, 1.0);
    let wt = rng.uniform_vec(cout * (cin / groups) * k * k, -0.5, 0.5);
    let b = rng.uniform_vec(cout, -1.0, 1.0);
    let xt = upload(&x, &[n, cin, h, w]).requires_grad_leaf();
    let wtt = upload(&wt, &[cout, cin / groups, k, k]).requires_grad_leaf();
    let bt = upload(&b, &[cout]).requires_grad_leaf();
    let y = conv::conv2d(&xt, &wtt, bias.then_some(&bt), cfg).unwrap();
    let s = ConvShape::new(&xt, &wtt, bias.then_some(&bt), cfg).unwrap();
    let label = format!("{:?} n={n} {cin}->{cout} {h}x{w} k={k} s={stride} p={pad} g={groups}", s.path);
    assert_eq!(y.dims(), &s.output_dims());
    let (x64, w64, b64) = (f64s(&x), f64s(&wt), f64s(&b));
    let want = reference::conv2d(&x64, &w64, bias.then_some(&b64[..]), &s);
    let taps = cin / groups * k * k;
    assert_close(&format!("{label} forward"), &y.to_vec().unwrap(), &want, dot_tolerance(taps), 1e-4);

    let dy = rng.uniform_vec(y.numel(), -1.0, 1.0);
    let loss = reduce::sum(&elementwise::mul(&y, &upload(&dy, y.dims())).unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    let (dx, dw, db) = reference::conv2d_backward(&x64, &w64, &f64s(&dy), &s);
    assert_close(
        &format!("{label} dx"),
        &grads.get(&xt).unwrap().to_vec().unwrap(),
        &dx,
        dot_tolerance(cout / groups * k * k),
        1e-4,
    );
    let positions = n * s.oh * s.ow;
    assert_close(
        &format!("{label} dw"),
        &grads.get(&wtt).unwrap().to_vec().unwrap(),
        &dw,
        dot_tolerance(positions),
        1e-3,
    );
    if bias {
        assert_close(
            &format!("{label} db"),
            &grads.get(&bt).unwrap().to_vec().unwrap(),
            &db,
            dot_tolerance(positions),
            1e-3,
        );
    }
}

#[test]
fn depthwise_conv_forward_and_backward() {
    // On the test device (texel mirrors where it has them) and with storage-buffer loads.
    let mut rng = rng("conv_depthwise");
    on_both_load_paths(|| {
        for &(n, c, h, w, k, stride) in &[
            (1, 1, 1, 1, 3, 1),
            (1, 7, 9, 13, 3, 1),
            (3, 7, 17, 19, 3, 2),
            (3, 72, 11, 13, 5, 2),
            (1, 120, 9, 15, 5, 1),
            (2, 16, 35, 30, 3, 2),
            // Rows of ≥ 24 outputs: the weight gradient's items of 8 (rows not a multiple of 8).
            (1, 5, 7, 53, 3, 1),
            (2, 6, 9, 61, 5, 2),
            // Rows of ≥ 48 outputs: items of 16 (not a multiple of 16; 3×3 and 5×5 at
            // strides 1 and 2, the 5×5 stride-2 window 35 inputs wide).
            (1, 3, 5, 50, 5, 1),
            (2, 4, 5, 101, 3, 2),
            (1, 3, 7, 97, 5, 2),
            // Rows a multiple of 4 wide: every window's misalignment is fixed (WIN_SHIFT),
            // pads 1 and 2 at strides 1 and 2 (and dx at stride 1 through the rotated kernel).
            (2, 5, 7, 12, 3, 1),
            (1, 9, 9, 20, 5, 1),
            (2, 4, 11, 16, 3, 2),
            (1, 3, 6, 24, 5, 2),
            // 512 items a channel or more: the weight gradient on 64 threads a channel (below,
            // as in every case above, on 8).
            (4, 3, 40, 40, 3, 1),
            (2, 5, 66, 30, 5, 1),
        ] {
            check(&Case { n, cin: c, cout: c, h, w, k, stride, pad: k / 2, groups: c, bias: false }, &mut rng);
        }
        let case = Case { n: 3, cin: 7, cout: 7, h: 10, w: 11, k: 3, stride: 1, pad: 1, groups: 7, bias: true };
        check(&case, &mut rng);
    });
}

/// The depthwise weight gradient at the main job's late-stage shapes (16 images at 6×11 and
/// 3×6, 3×3 and 5×5) on 8 threads a channel (the default below `NARROW_ITEMS` items) and on
/// 64 (the twin), both against the f64 reference. Tolerance: `dot_tolerance(N·OH·OW)`.
#[test]
fn depthwise_weight_gradient_on_narrow_and_wide_workgroups() {
    let mut rng = rng("conv_depthwise_narrow");
    for (n, c, h, w, k) in [(16, 6, 6, 11, 3), (16, 5, 3, 6, 5), (3, 4, 9, 13, 5)] {
        let cfg = Conv2dConfig { stride: 1, padding: k / 2, groups: c };
        let x = rng.uniform_vec(n * c * h * w, -1.0, 1.0);
        let wt = rng.uniform_vec(c * k * k, -0.5, 0.5);
        let (xt, wtt) = (upload(&x, &[n, c, h, w]), upload(&wt, &[c, 1, k, k]));
        let s = ConvShape::new(&xt, &wtt, None, cfg).unwrap();
        let dy = rng.uniform_vec(n * c * s.oh * s.ow, -1.0, 1.0);
        let (_, want, _) = reference::conv2d_backward(&f64s(&x), &f64s(&wt), &f64s(&dy), &s);
        let dyt = upload(&dy, &s.output_dims());
        for narrow in [true, false] {
            let dw = conv_depthwise::backward_weight_with(&dyt, &xt, &s, None, (true, narrow)).unwrap().expect("fresh");
            let label = format!("dw {n}x{c}x{h}x{w} k={k} narrow {narrow}");
            assert_close(&label, &dw.to_vec().unwrap(), &want, dot_tolerance(n * s.oh * s.ow), 1e-3);
        }
    }
}

#[test]
fn dense_conv_forward_and_backward() {
    let mut rng = rng("conv_dense");
    // The stem (3 → 16, 3×3, stride 2, pad 1) at odd sizes (135 → 68), and other dense cases.
    check(&Case { n: 1, cin: 3, cout: 16, h: 135, w: 41, k: 3, stride: 2, pad: 1, groups: 1, bias: false }, &mut rng);
    check(&Case { n: 3, cin: 3, cout: 16, h: 17, w: 23, k: 3, stride: 2, pad: 1, groups: 1, bias: true }, &mut rng);
    check(&Case { n: 1, cin: 3, cout: 16, h: 19, w: 57, k: 3, stride: 2, pad: 1, groups: 1, bias: false }, &mut rng);
    check(&Case { n: 2, cin: 5, cout: 7, h: 8, w: 9, k: 5, stride: 1, pad: 2, groups: 1, bias: true }, &mut rng);
    check(&Case { n: 1, cin: 2, cout: 3, h: 6, w: 6, k: 3, stride: 3, pad: 0, groups: 1, bias: false }, &mut rng);
    // Stride 4: the weight gradient's window of 8 outputs (31 inputs) does not fit, so items of 4.
    check(&Case { n: 2, cin: 2, cout: 3, h: 13, w: 29, k: 3, stride: 4, pad: 1, groups: 1, bias: false }, &mut rng);
}

#[test]
fn pointwise_conv_forward_and_backward() {
    // On the test device (texel mirrors where it has them) and with storage-buffer loads.
    let mut rng = rng("conv_pointwise");
    on_both_load_paths(|| {
        for &(n, cin, cout, h, w) in &[
            (1, 1, 1, 1, 1),
            (3, 7, 5, 9, 15),
            (2, 40, 120, 6, 10),
            (1, 120, 72, 17, 19),
            (3, 16, 24, 4, 5),
            (2, 8, 12, 23, 28),
        ] {
            check(&Case { n, cin, cout, h, w, k: 1, stride: 1, pad: 0, groups: 1, bias: false }, &mut rng);
        }
        let case = Case { n: 3, cin: 12, cout: 8, h: 5, w: 7, k: 1, stride: 1, pad: 0, groups: 1, bias: true };
        check(&case, &mut rng);
    });
}

/// The forward tile fitted to the row: the narrowest of 4, 8, 12, 16 outputs a thread that
/// needs no more threads a row than the widest whose window fits.
#[test]
fn depthwise_tiles_are_fitted_to_the_row() {
    // (outputs a row, stride, kernel, tile)
    for (ow, stride, k, want) in [
        (6, 1, 5, 8),
        (11, 1, 3, 12),
        (22, 1, 3, 12),
        (13, 1, 3, 16),
        (43, 1, 3, 16),
        (85, 2, 3, 16),
        (3, 1, 3, 4),
        (20, 1, 5, 12),
        (11, 2, 5, 12),
        // A 7×7 stride-3 window fits 8 outputs at most: an 11-output row takes two of 8.
        (11, 3, 7, 8),
    ] {
        assert_eq!(conv_depthwise::row_fitted_tile(ow, stride, k), want, "ow {ow} stride {stride} k {k}");
    }
}

#[test]
fn conv_paths_are_chosen_by_shape() {
    let x = upload(&[0.0; 2 * 8 * 5 * 5], &[2, 8, 5, 5]);
    let path =
        |w: &[usize], cfg| ConvShape::new(&x, &upload(&vec![0.0; w.iter().product()], w), None, cfg).unwrap().path;
    assert_eq!(path(&[4, 8, 1, 1], Conv2dConfig::default()), ConvPath::Pointwise);
    assert_eq!(path(&[8, 1, 3, 3], Conv2dConfig { stride: 2, padding: 1, groups: 8 }), ConvPath::Depthwise);
    assert_eq!(path(&[4, 8, 3, 3], Conv2dConfig { stride: 1, padding: 1, groups: 1 }), ConvPath::Dense);
    assert_eq!(path(&[4, 8, 1, 1], Conv2dConfig { stride: 2, padding: 0, groups: 1 }), ConvPath::Dense);
    let e =
        ConvShape::new(&x, &upload(&[0.0; 36], &[4, 1, 3, 3]), None, Conv2dConfig { stride: 1, padding: 1, groups: 1 })
            .unwrap_err();
    assert!(e.to_string().contains("[2, 8, 5, 5]") && e.to_string().contains("[4, 1, 3, 3]"), "{e}");
    assert_eq!(conv::output_size(135, 3, 2, 1).unwrap(), 68);
    assert_eq!(conv::output_size(9, 5, 1, 2).unwrap(), 9);
}

#[test]
fn forward_variants_agree_with_reference() {
    let mut rng = rng("conv_variants");
    // Rows of 14, 11 and 22 inputs: at stride 1 the row-fitted tiles are 16, 12 and two of
    // 12; at stride 2 (7, 6 and 11 outputs) 8, 8 and 12.
    for dims in [[2usize, 9, 13, 14], [3, 5, 6, 11], [2, 3, 5, 22]] {
        let c = dims[1];
        let x = rng.uniform_vec(dims.iter().product(), -1.0, 1.0);
        let xt = upload(&x, &dims);
        // (7, 3): a window over 24 inputs, where the 8-wide tiles fall back to the direct kernel.
        for &(k, stride) in &[(3usize, 1usize), (3, 2), (5, 1), (5, 2), (7, 3)] {
            let cfg = Conv2dConfig { stride, padding: k / 2, groups: c };
            let w = rng.uniform_vec(c * k * k, -0.5, 0.5);
            let wt = upload(&w, &[c, 1, k, k]);
            let s = ConvShape::new(&xt, &wt, None, cfg).unwrap();
            let want = reference::conv2d(&f64s(&x), &f64s(&w), None, &s);
            use conv_depthwise::DepthwiseForwardKernel;
            for v in DepthwiseForwardKernel::ALL {
                let y = conv_depthwise::forward(&xt, &wt, None, &s, v).unwrap();
                let label = format!("depthwise {v:?} {dims:?} k={k} s={stride}");
                assert_close(&label, &y.to_vec().unwrap(), &want, 2e-6, 1e-5);
            }
        }
    }
    let x = rng.uniform_vec(2 * 9 * 13 * 14, -1.0, 1.0);
    let xt = upload(&x, &[2, 9, 13, 14]);
    // Dense: (cout, k, stride, padding); the second fills more than one GEMM tile row, the
    // last has a row window over 16 inputs (the row-tiled kernel falls back to the tiled one).
    for &(cout, k, stride, padding) in &[(11usize, 3usize, 2usize, 1usize), (37, 5, 1, 2), (3, 3, 1, 0), (5, 7, 4, 3)] {
        let w = rng.uniform_vec(cout * 9 * k * k, -0.5, 0.5);
        let wt = upload(&w, &[cout, 9, k, k]);
        let b = rng.uniform_vec(cout, -1.0, 1.0);
        let bt = upload(&b, &[cout]);
        let cfg = Conv2dConfig { stride, padding, groups: 1 };
        let s = ConvShape::new(&xt, &wt, Some(&bt), cfg).unwrap();
        let want = reference::conv2d(&f64s(&x), &f64s(&w), Some(&f64s(&b)), &s);
        for v in [
            DenseConvKernel::Direct,
            DenseConvKernel::Tiled,
            DenseConvKernel::Rows,
            DenseConvKernel::RowsTexels,
            DenseConvKernel::Im2colGemm,
        ] {
            let y = variants::dense_forward_with(&xt, &wt, Some(&bt), &s, v, FusedActivation::None).unwrap();
            let label = format!("dense {v:?} cout={cout} k={k} s={stride} p={padding}");
            assert_close(&label, &y.to_vec().unwrap(), &want, dot_tolerance(9 * k * k), 1e-4);
        }
    }
}

#[test]
fn pointwise_weight_gradient_kernels_match_reference() {
    // dW = Σ_n dY[n]·X[n]ᵀ by the NT-dot kernel (through texel mirrors where the device has
    // them, and with storage-buffer loads) and by the GEMM route, fresh outputs: planes
    // whose K = H·W splits into several chunks with a partial last one (2·900 pixels), and
    // a small plane folded to NHWC by the GEMM route.
    use variants::PointwiseWeightGradKernel as Kernel;
    let mut rng = rng("conv_pointwise_dw");
    // Planes not a multiple of 4 (510, 135, 1035), which the NT-dot kernels leave to the
    // GEMM route.
    for (n, cin, cout, h, w) in [
        (2usize, 12usize, 20usize, 30usize, 30usize),
        (3, 8, 4, 6, 10),
        (1, 16, 24, 17, 28),
        (2, 12, 8, 17, 30),
        (3, 4, 8, 9, 15),
        (1, 8, 4, 23, 45),
        // The GEMM route's K split into chunks of whole images: 8 chunks of 510 rows (dW),
        // 2 chunks of 270 (dWᵀ, Cin < Cout).
        (8, 8, 4, 17, 30),
        (4, 4, 12, 9, 15),
    ] {
        let x = rng.uniform_vec(n * cin * h * w, -1.0, 1.0);
        let wv = rng.uniform_vec(cout * cin, -0.5, 0.5);
        let (xt, wt) = (upload(&x, &[n, cin, h, w]), upload(&wv, &[cout, cin, 1, 1]));
        let s = ConvShape::new(&xt, &wt, None, Conv2dConfig::default()).unwrap();
        let dy = rng.uniform_vec(n * cout * h * w, -1.0, 1.0);
        let gt = upload(&dy, &s.output_dims());
        let (_, want, _) = reference::conv2d_backward(&f64s(&x), &f64s(&wv), &f64s(&dy), &s);
        for kernel in [Kernel::NtDot, Kernel::NtDotBuffers, Kernel::Gemm] {
            let dw = variants::pointwise_backward_weight_with(&gt, &xt, &s, None, kernel).unwrap().expect("fresh");
            let label = format!("pointwise dW {kernel:?} n={n} {cin}->{cout} {h}x{w}");
            // Each output sums K = n·h·w products of [−1, 1] values (|dW| up to ≈ 50 at
            // K = 1800): the max abs limit grows with K, 4e-6·K (errors of 1.1e-4 measured
            // at K = 1800, a 65× margin).
            let k = n * h * w;
            assert_close(&label, &dw.to_vec().unwrap(), &want, dot_tolerance(k), 4e-6 * k as f64);
        }
    }
}

/// f64 activations as the fused kernels apply them (elementwise.wgsl's definitions).
fn activate(a: Activation, v: f64) -> f64 {
    match a {
        Activation::Relu => v.max(0.0),
        Activation::Hardswish => v * (v + 3.0).clamp(0.0, 6.0) / 6.0,
        Activation::Hardsigmoid => (v + 3.0).clamp(0.0, 6.0) / 6.0,
    }
}

#[test]
fn fused_activation_matches_conv_then_activation() {
    // Every forward kernel with the activation in its store, against the f64 convolution
    // followed by the f64 activation (the unfused reference), outputs poisoned with NaN:
    // (n, cin, cout, h, w, k, stride, groups) covering the pointwise paths (large planes:
    // batched vec4 GEMM; 6×11 and 4×5 planes: gemm_planes and the vec4 planes mode; 7 output
    // channels: the transposes and the scalar GEMM), depthwise (8-wide tiles, and direct for
    // a window over 24 inputs) and dense (row tiles for the stem, the tiled kernel for a row
    // window over 16 inputs, direct below 8 channels, im2col + GEMM).
    let mut rng = rng("conv_fused_activation");
    let cases = [
        (2usize, 12usize, 20usize, 32usize, 36usize, 1usize, 1usize, 1usize),
        (3, 16, 24, 6, 11, 1, 1, 1),
        (3, 8, 36, 4, 5, 1, 1, 1),
        (3, 9, 7, 6, 11, 1, 1, 1),
        (2, 7, 7, 19, 23, 3, 2, 7),
        (2, 5, 5, 13, 40, 13, 2, 5),
        (2, 3, 16, 21, 29, 3, 2, 1),
        (1, 3, 16, 21, 29, 7, 4, 1),
        (1, 4, 5, 9, 10, 3, 1, 1),
        (1, 8, 40, 9, 13, 3, 1, 1),
    ];
    for (n, cin, cout, h, w, k, stride, groups) in cases {
        let cfg = Conv2dConfig { stride, padding: k / 2, groups };
        let x = rng.uniform_vec(n * cin * h * w, -2.0, 2.0);
        let wv = rng.uniform_vec(cout * cin / groups * k * k, -1.0, 1.0);
        let b = rng.uniform_vec(cout, -1.0, 1.0);
        let (xt, wt, bt) = (upload(&x, &[n, cin, h, w]), upload(&wv, &[cout, cin / groups, k, k]), upload(&b, &[cout]));
        let s = ConvShape::new(&xt, &wt, Some(&bt), cfg).unwrap();
        let z = reference::conv2d(&f64s(&x), &f64s(&wv), Some(&f64s(&b)), &s);
        assert!(z.iter().any(|v| *v < -3.0) && z.iter().any(|v| *v > 3.0), "{s:?}: pre-activations span both kinks");
        for act in [Activation::Relu, Activation::Hardswish] {
            let y = conv::conv2d_activation(&xt, &wt, Some(&bt), cfg, Some(act)).unwrap();
            let want: Vec<f64> = z.iter().map(|&v| activate(act, v)).collect();
            let label = format!("{:?} {act:?} n={n} {cin}->{cout} {h}x{w} k={k} s={stride} g={groups}", s.path);
            // dot_tolerance(K) is the f32 dot product's a-priori bound relative to |z| (the
            // errors measured sit well below it); the activation scales an error by its slope
            // (≤ 1.5, hard-swish near 3) and keeps about 0.7 of the reference's norm (ReLU of
            // values symmetric about 0): twice the bound.
            assert_close(&label, &y.to_vec().unwrap(), &want, 2.0 * dot_tolerance(cin / groups * k * k), 1e-4);
        }
    }
    // Hard-sigmoid has no fused form; under autograd the fused op refuses parameters.
    let (x, w) = (upload(&[0.5; 8], &[1, 2, 2, 2]), upload(&[0.5; 4], &[2, 2, 1, 1]));
    let cfg = Conv2dConfig { stride: 1, padding: 0, groups: 1 };
    assert!(conv::conv2d_activation(&x, &w, None, cfg, Some(Activation::Hardsigmoid)).is_err());
    let e = conv::conv2d_activation(&x, &w.requires_grad_leaf(), None, cfg, Some(Activation::Relu)).unwrap_err();
    assert!(e.to_string().contains("no backward"), "{e}");
    assert_eq!(FusedActivation::of(None).unwrap(), FusedActivation::None);
}

#[test]
fn backward_kernels_accumulate_into_existing_gradients() {
    let mut rng = rng("conv_accumulate");
    for (groups, cout, k) in [(6usize, 6usize, 3usize), (1, 4, 3), (1, 4, 1)] {
        let (n, cin, h, w) = (2, 6, 7, 9);
        let stride = if k == 1 { 1 } else { 2 };
        let cfg = Conv2dConfig { stride, padding: k / 2, groups };
        let x = rng.uniform_vec(n * cin * h * w, -1.0, 1.0);
        let wv = rng.uniform_vec(cout * cin / groups * k * k, -0.5, 0.5);
        let (xt, wt) = (upload(&x, &[n, cin, h, w]), upload(&wv, &[cout, cin / groups, k, k]));
        let s = ConvShape::new(&xt, &wt, None, cfg).unwrap();
        let dy = rng.uniform_vec(n * cout * s.oh * s.ow, -1.0, 1.0);
        let gt = upload(&dy, &s.output_dims());
        let (dx, dw, _) = reference::conv2d_backward(&f64s(&x), &f64s(&wv), &f64s(&dy), &s);
        let start_x = rng.uniform_vec(x.len(), -1.0, 1.0);
        let start_w = rng.uniform_vec(wv.len(), -1.0, 1.0);
        let acc_x = upload(&start_x, &[n, cin, h, w]);
        let acc_w = upload(&start_w, wt.dims());
        let (rx, rw) = match s.path {
            ConvPath::Depthwise => (
                conv_depthwise::backward_input(&gt, &wt, &s, Some(&acc_x)),
                conv_depthwise::backward_weight(&gt, &xt, &s, Some(&acc_w)),
            ),
            ConvPath::Dense => (
                conv_dense::backward_input(&gt, &wt, &s, Some(&acc_x)),
                conv_dense::backward_weight(&gt, &xt, &s, Some(&acc_w)),
            ),
            ConvPath::Pointwise => (
                conv::pointwise_backward_input(&gt, &wt, &s, Some(&acc_x)),
                conv::pointwise_backward_weight(&gt, &xt, &s, Some(&acc_w)),
            ),
        };
        assert!(rx.unwrap().is_none() && rw.unwrap().is_none());
        let want_x: Vec<f64> = dx.iter().zip(&start_x).map(|(d, s)| d + *s as f64).collect();
        let want_w: Vec<f64> = dw.iter().zip(&start_w).map(|(d, s)| d + *s as f64).collect();
        assert_close(&format!("{:?} accumulated dx", s.path), &acc_x.to_vec().unwrap(), &want_x, 1e-5, 1e-4);
        assert_close(&format!("{:?} accumulated dw", s.path), &acc_w.to_vec().unwrap(), &want_w, 1e-5, 1e-3);
    }
}

#[test]
fn conv_reference_gradients_match_finite_differences() {
    let mut rng = rng("conv_fd");
    for (groups, cout, k, stride) in [(1usize, 3usize, 3usize, 2usize), (2, 2, 3, 1), (1, 2, 1, 1)] {
        let (n, cin, h, w) = (1, 2, 5, 4);
        let cfg = Conv2dConfig { stride, padding: k / 2, groups };
        let x: Vec<f64> = (0..n * cin * h * w).map(|_| rng.range(-1.0, 1.0)).collect();
        let wv: Vec<f64> = (0..cout * cin / groups * k * k).map(|_| rng.range(-1.0, 1.0)).collect();
        let xt = Tensor::from_slice(gpu(), &vec![0.0; x.len()], [n, cin, h, w]).unwrap();
        let wt = Tensor::from_slice(gpu(), &vec![0.0; wv.len()], [cout, cin / groups, k, k]).unwrap();
        let s = ConvShape::new(&xt, &wt, None, cfg).unwrap();
        let dy: Vec<f64> = (0..n * cout * s.oh * s.ow).map(|_| rng.range(-1.0, 1.0)).collect();
        let loss = |xv: &[f64], wv: &[f64]| {
            reference::conv2d(xv, wv, None, &s).iter().zip(&dy).map(|(a, b)| a * b).sum::<f64>()
        };
        let (dx, dw, _) = reference::conv2d_backward(&x, &wv, &dy, &s);
        assert_close_f64("fd dx", &finite_diff(|v| loss(v, &wv), &x, 1e-6), &dx, 1e-7);
        assert_close_f64("fd dw", &finite_diff(|v| loss(&x, v), &wv, 1e-6), &dw, 1e-7);
    }
}

#[test]
fn conv_matches_pytorch_fixtures() {
    for name in [
        "conv_dense_stem",
        "conv_dense_bias",
        "conv_depthwise_k3_s1",
        "conv_depthwise_k3_s2",
        "conv_depthwise_k5_s1",
        "conv_depthwise_k5_s2",
        "conv_pointwise",
    ] {
        let f = Fixture::load(name);
        let cfg_v = f.values("config");
        let cfg = Conv2dConfig { stride: cfg_v[0] as usize, padding: cfg_v[1] as usize, groups: cfg_v[2] as usize };
        let x = f.tensor("input").requires_grad_leaf();
        let w = f.tensor("weight").requires_grad_leaf();
        let b = f.has("bias").then(|| f.tensor("bias").requires_grad_leaf());
        let y = conv::conv2d(&x, &w, b.as_ref(), cfg).unwrap();
        assert_eq!(y.dims(), f.shape("output"), "{name}: output shape");
        assert_close(&format!("{name} output"), &y.to_vec().unwrap(), &f.f64("output"), 1e-5, 1e-4);
        let loss = reduce::sum(&elementwise::mul(&y, &f.tensor("grad_output")).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        assert_close(
            &format!("{name} grad_input"),
            &grads.get(&x).unwrap().to_vec().unwrap(),
            &f.f64("grad_input"),
            1e-5,
            1e-4,
        );
        assert_close(
            &format!("{name} grad_weight"),
            &grads.get(&w).unwrap().to_vec().unwrap(),
            &f.f64("grad_weight"),
            1e-5,
            1e-3,
        );
        if let Some(b) = &b {
            assert_close(
                &format!("{name} grad_bias"),
                &grads.get(b).unwrap().to_vec().unwrap(),
                &f.f64("grad_bias"),
                1e-5,
                1e-3,
            );
        }
    }
}
