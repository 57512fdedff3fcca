//! The dense convolution (the stem's 3×3 stride-2 path, `ops::conv::dense`): its texel-mirror
//! forward against the reference, the weight-gradient kernels and their channel groups, and
//! the forward kernel chosen by shape. Tolerance: `dot_tolerance(K)` as in the parent module.

use relmobnet::ops::conv::{reference, Conv2dConfig, ConvShape};
use relmobnet::ops::elementwise::FusedActivation;
use relmobnet::ops::variants::{self, DenseConvKernel};
use relmobnet::Tensor;

use crate::common::*;

#[test]
fn stem_forward_through_texels_matches_reference() {
    // forward_rows_texels (x's windows and the K-major weights through texel mirrors) on a
    // device of its own, whose kernel profile proves it ran and did not fall back: the stem
    // at odd sizes (135 × 41 → 68 × 21, 19 × 57), Cout 12 and 20 (the second texel group of
    // the last 8 channels clamped), a 5×5 stride-1 kernel, rows a multiple of 4 wide (48, 12:
    // the windows' fixed misalignment, WIN_SHIFT), a bias and the stem's fused hard-swish. Tolerance dot_tolerance(Cin·k²) as the other dense forwards, the same f32
    // products summed in a different order.
    let gpu = relmobnet::Gpu::new().unwrap();
    gpu.set_texels(true).expect("the test adapter reads through texel mirrors");
    gpu.set_poison_outputs(true);
    let mut rng = rng("conv_dense_rows_texels");
    let hardswish = |v: f64| v * (v + 3.0).clamp(0.0, 6.0) / 6.0;
    for &(n, cin, cout, h, w, k, stride, pad) in &[
        (2usize, 3usize, 16usize, 135usize, 41usize, 3usize, 2usize, 1usize),
        (1, 3, 12, 19, 57, 3, 2, 1),
        (3, 2, 20, 9, 13, 5, 1, 2),
        (1, 3, 16, 23, 48, 3, 2, 1),
        (2, 2, 8, 7, 12, 5, 1, 2),
    ] {
        let x = rng.uniform_vec(n * cin * h * w, -1.0, 1.0);
        let wv = rng.uniform_vec(cout * cin * k * k, -0.5, 0.5);
        let b = rng.uniform_vec(cout, -1.0, 1.0);
        let (xt, wt) = (
            Tensor::from_slice(&gpu, &x, [n, cin, h, w]).unwrap(),
            Tensor::from_slice(&gpu, &wv, [cout, cin, k, k]).unwrap(),
        );
        let bt = Tensor::from_slice(&gpu, &b, [cout]).unwrap();
        let s = ConvShape::new(&xt, &wt, Some(&bt), Conv2dConfig { stride, padding: pad, groups: 1 }).unwrap();
        let want: Vec<f64> =
            reference::conv2d(&f64s(&x), &f64s(&wv), Some(&f64s(&b)), &s).into_iter().map(hardswish).collect();
        gpu.profile_kernels(true).unwrap();
        let y = variants::dense_forward_with(
            &xt,
            &wt,
            Some(&bt),
            &s,
            DenseConvKernel::RowsTexels,
            FusedActivation::Hardswish,
        )
        .unwrap();
        let ran = gpu.profile_kernels(false).unwrap();
        assert!(
            ran.iter().any(|(kernel, _, _)| kernel == "conv_dense::forward_rows_texels"),
            "the texel kernel did not run for cout {cout}: {ran:?}"
        );
        let label = format!("rows through texels n={n} cout={cout} {h}x{w} k={k} s={stride}");
        assert_close(&label, &y.to_vec().unwrap(), &want, dot_tolerance(cin * k * k), 1e-4);
    }
}

#[test]
fn dense_weight_gradient_kernels_match_reference() {
    // On the test device (texel mirrors where it has them) and with storage-buffer loads.
    let mut rng = rng("conv_dense_dw");
    on_both_load_paths(|| dense_weight_gradient_case(&mut rng));
}

fn dense_weight_gradient_case(rng: &mut relmobnet::rng::Rng) {
    use variants::DenseWeightGradient as Kernel;
    // (n, cin, cout, h, w, k, stride, pad): the stem at odd sizes (rows of 15 outputs: items
    // of 4; of 25: items of 8), a wide 5×5, stride 3, and a 7×7 that only the per-pair kernel
    // holds; cout 16 and 4 run the channel groups, 7 and 3 fall back to one pair per group.
    for (n, cin, cout, h, w, k, stride, pad) in [
        (3usize, 3usize, 16usize, 37usize, 29usize, 3usize, 2usize, 1usize),
        (2, 3, 16, 11, 49, 3, 2, 1),
        (2, 5, 7, 11, 13, 5, 1, 2),
        (2, 2, 4, 9, 26, 5, 1, 2),
        (1, 2, 3, 13, 10, 3, 3, 0),
        (2, 3, 4, 9, 11, 7, 1, 3),
    ] {
        let cfg = Conv2dConfig { stride, padding: pad, groups: 1 };
        let x = rng.uniform_vec(n * cin * h * w, -1.0, 1.0);
        let wv = rng.uniform_vec(cout * cin * k * k, -0.5, 0.5);
        let (xt, wt) = (upload(&x, &[n, cin, h, w]), upload(&wv, &[cout, cin, k, k]));
        let s = ConvShape::new(&xt, &wt, None, cfg).unwrap();
        let dy = rng.uniform_vec(n * cout * s.oh * s.ow, -1.0, 1.0);
        let gt = upload(&dy, &s.output_dims());
        let (_, want, _) = reference::conv2d_backward(&f64s(&x), &f64s(&wv), &f64s(&dy), &s);
        let fits = k <= 5;
        assert_eq!(Kernel::choose(&s), if fits { Kernel::ChannelGroups } else { Kernel::PerPair }, "k={k} s={stride}");
        let mut tiled = None;
        for kernel in [Kernel::PerPair, Kernel::Tiled, Kernel::ChannelGroups] {
            let label = format!("dense dW {kernel:?} {cin}->{cout} {h}x{w} k={k} s={stride}");
            let got = variants::dense_backward_weight_with(&gt, &xt, &s, None, kernel);
            if kernel != Kernel::PerPair && !fits {
                assert!(got.is_err(), "{label}: a 7×7 kernel must be refused by the tiles");
                continue;
            }
            let dw = got.unwrap().expect("a fresh gradient").to_vec().unwrap();
            assert_close(&label, &dw, &want, dot_tolerance(n * s.oh * s.ow), 1e-4);
            // The groups walk each pair's items and sum them as the per-pair tiles do.
            match kernel {
                Kernel::Tiled => tiled = Some(dw),
                Kernel::ChannelGroups => assert!(tiled.as_ref() == Some(&dw), "{label}: not the tiles' bits"),
                Kernel::PerPair => {}
            }
        }
    }
}

#[test]
fn dense_weight_channel_groups_run_where_they_apply() {
    // On a device of its own, whose kernel profile shows which weight gradient ran: the
    // channel groups where cout is a multiple of 4 (checked against the f64 reference by
    // dense_weight_gradient_kernels_match_reference), the per-pair tiles otherwise.
    let gpu = relmobnet::Gpu::new().unwrap();
    gpu.set_poison_outputs(true);
    gpu.set_texels(true).expect("the test adapter reads through texel mirrors");
    let mut rng = rng("conv_dense_dw_groups");
    for (cout, grouped) in [(16usize, true), (8, true), (7, false), (2, false)] {
        let (n, cin, h, w, k) = (2usize, 3usize, 15usize, 50usize, 3usize);
        let cfg = Conv2dConfig { stride: 2, padding: 1, groups: 1 };
        let x = Tensor::from_slice(&gpu, &rng.uniform_vec(n * cin * h * w, -1.0, 1.0), [n, cin, h, w]).unwrap();
        let wt = Tensor::zeros(&gpu, [cout, cin, k, k]).unwrap();
        let s = ConvShape::new(&x, &wt, None, cfg).unwrap();
        let dy = rng.uniform_vec(n * cout * s.oh * s.ow, -1.0, 1.0);
        let g = Tensor::from_slice(&gpu, &dy, s.output_dims()).unwrap();
        gpu.profile_kernels(true).unwrap();
        let dw = variants::dense_backward_weight_with(&g, &x, &s, None, variants::DenseWeightGradient::ChannelGroups);
        let ran = gpu.profile_kernels(false).unwrap();
        dw.unwrap().expect("a fresh gradient");
        let names: Vec<&str> = ran.iter().map(|(name, _, _)| name.as_str()).filter(|n| n.starts_with("conv")).collect();
        let want =
            if grouped { "conv_depthwise::dense_weight_texels" } else { "conv_depthwise::backward_weight_texels" };
        assert_eq!(names, [want], "cout {cout}");
    }
}

#[test]
fn dense_forward_kernel_is_chosen_by_shape() {
    let shape = |n, cin, hw, cout, k| {
        let x = Tensor::zeros(gpu(), [n, cin, hw, hw]).unwrap();
        let w = Tensor::zeros(gpu(), [cout, cin, k, k]).unwrap();
        ConvShape::new(&x, &w, None, Conv2dConfig { stride: 1, padding: k / 2, groups: 1 }).unwrap()
    };
    // The MobileNetV3 stem (16 output channels) takes the row-tiled kernel, through texel
    // mirrors where the device has them (and on the storage-buffer device not).
    on_both_load_paths(|| {
        let rows = if gpu().texels() { DenseConvKernel::RowsTexels } else { DenseConvKernel::Rows };
        assert_eq!(DenseConvKernel::choose(gpu(), &shape(2, 3, 16, 16, 3)), rows);
        assert_eq!(DenseConvKernel::choose(gpu(), &shape(1, 32, 16, 3, 9)), DenseConvKernel::Direct);
        assert_eq!(DenseConvKernel::choose(gpu(), &shape(1, 128, 16, 128, 3)), DenseConvKernel::Im2colGemm);
        // Patches over the 256 MiB budget: 2 · 32 · 81 · 200² floats = 830 MB.
        assert_eq!(DenseConvKernel::choose(gpu(), &shape(2, 32, 200, 32, 9)), rows);
    });
}
