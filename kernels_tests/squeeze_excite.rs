//! Squeeze-excite: the channel-wise multiply kernels against the analytic f64 gradient, and
//! the whole block (pool → fc1 → ReLU → fc2 → hard-sigmoid → multiply) against an f64
//! reference and finite differences of it. Tolerance: the block chains a mean over H·W,
//! two small linear layers and the multiply, each with f32 errors ≲ 1e-6 relative:
//! rel L2 1e-5 for values, and for gradients compared with finite differences of the f64
//! reference (themselves accurate to ≈1e-9) rel L2 1e-4.

use relmobnet::ops::squeeze_excite::{scale_channels_with, squeeze_excite, ScaleKernel};
use relmobnet::ops::{elementwise, reduce};

use crate::common::*;

#[test]
fn scale_channels_forward_and_backward() {
    let mut rng = rng("se_scale");
    // 600 planes take the thread-per-plane scale gradient, the others a workgroup per plane;
    // under Auto, the shapes with N·C·HW a multiple of 4 take the vec4 multiply (in all but
    // 2×72×17×30 a plane ends inside a vec4), the others stay scalar.
    let shapes = [(1usize, 1usize, 1usize, 1usize), (3, 7, 5, 9), (2, 72, 17, 30), (4, 120, 9, 15), (2, 300, 3, 5)];
    for (&(n, c, h, w), kernel) in shapes.iter().flat_map(|s| [(s, ScaleKernel::Auto), (s, ScaleKernel::Scalar)]) {
        let hw = h * w;
        let x = rng.uniform_vec(n * c * hw, -1.0, 1.0);
        let s = rng.uniform_vec(n * c, 0.0, 1.0);
        let xt = upload(&x, &[n, c, h, w]).requires_grad_leaf();
        let st = upload(&s, &[n, c]).requires_grad_leaf();
        let y = scale_channels_with(&xt, &st, kernel).unwrap();
        let want: Vec<f64> = x.iter().enumerate().map(|(e, v)| *v as f64 * s[e / hw] as f64).collect();
        let label = format!("scale_channels {n}x{c}x{h}x{w} {kernel:?}");
        assert_close(&label, &y.to_vec().unwrap(), &want, 1e-6, 1e-6);
        let dy = rng.uniform_vec(x.len(), -1.0, 1.0);
        let grads = reduce::sum(&elementwise::mul(&y, &upload(&dy, y.dims())).unwrap()).unwrap().backward().unwrap();
        let dx: Vec<f64> = dy.iter().enumerate().map(|(e, g)| *g as f64 * s[e / hw] as f64).collect();
        let ds: Vec<f64> =
            (0..n * c).map(|p| (0..hw).map(|i| dy[p * hw + i] as f64 * x[p * hw + i] as f64).sum()).collect();
        assert_close(&format!("{label} dx"), &grads.get(&xt).unwrap().to_vec().unwrap(), &dx, 1e-6, 1e-6);
        let ds_got = grads.get(&st).unwrap().to_vec().unwrap();
        assert_close(&format!("{label} ds"), &ds_got, &ds, dot_tolerance(hw), 1e-4);
    }
}

/// f64 reference of the block (fc1 = (w1, b1), fc2 = (w2, b2); x [n, c, hw], sq hidden
/// channels): returns y.
fn se_reference(
    x: &[f64],
    (w1, b1): (&[f64], &[f64]),
    (w2, b2): (&[f64], &[f64]),
    [n, c, hw, sq]: [usize; 4],
) -> Vec<f64> {
    let mut y = vec![0.0; x.len()];
    for i in 0..n {
        let pooled: Vec<f64> =
            (0..c).map(|ch| x[(i * c + ch) * hw..(i * c + ch + 1) * hw].iter().sum::<f64>() / hw as f64).collect();
        let hidden: Vec<f64> =
            (0..sq).map(|j| (b1[j] + (0..c).map(|ch| w1[j * c + ch] * pooled[ch]).sum::<f64>()).max(0.0)).collect();
        for ch in 0..c {
            let z = b2[ch] + (0..sq).map(|j| w2[ch * sq + j] * hidden[j]).sum::<f64>();
            let s = (z + 3.0).clamp(0.0, 6.0) / 6.0;
            for k in 0..hw {
                y[(i * c + ch) * hw + k] = x[(i * c + ch) * hw + k] * s;
            }
        }
    }
    y
}

#[test]
fn squeeze_excite_block_matches_reference_and_finite_differences() {
    let mut rng = rng("se_block");
    let (n, c, h, w, sq) = (2, 7, 3, 5, 8);
    let hw = h * w;
    let x = rng.uniform_vec(n * c * hw, -1.0, 1.0);
    let w1 = rng.uniform_vec(sq * c, -0.5, 0.5);
    let b1 = rng.uniform_vec(sq, 0.1, 0.5);
    let w2 = rng.uniform_vec(c * sq, -0.5, 0.5);
    let b2 = rng.uniform_vec(c, -0.5, 0.5);
    let t = |v: &[f32], s: &[usize]| upload(v, s).requires_grad_leaf();
    let (xt, w1t, b1t, w2t, b2t) =
        (t(&x, &[n, c, h, w]), t(&w1, &[sq, c, 1, 1]), t(&b1, &[sq]), t(&w2, &[c, sq, 1, 1]), t(&b2, &[c]));
    let y = squeeze_excite(&xt, &w1t, &b1t, &w2t, &b2t).unwrap();
    let (x64, w164, b164, w264, b264) = (f64s(&x), f64s(&w1), f64s(&b1), f64s(&w2), f64s(&b2));
    let want = se_reference(&x64, (&w164, &b164), (&w264, &b264), [n, c, hw, sq]);
    assert_close("squeeze_excite", &y.to_vec().unwrap(), &want, 1e-5, 1e-5);

    let dy = rng.uniform_vec(x.len(), -1.0, 1.0);
    let dy64 = f64s(&dy);
    let grads = reduce::sum(&elementwise::mul(&y, &upload(&dy, y.dims())).unwrap()).unwrap().backward().unwrap();
    let loss = |xv: &[f64], a: &[f64], b: &[f64], cc: &[f64], d: &[f64]| {
        se_reference(xv, (a, b), (cc, d), [n, c, hw, sq]).iter().zip(&dy64).map(|(p, q)| p * q).sum::<f64>()
    };
    let checks: [(&str, &relmobnet::Tensor, Vec<f64>); 5] = [
        ("dx", &xt, finite_diff(|v| loss(v, &w164, &b164, &w264, &b264), &x64, 1e-6)),
        ("d fc1.weight", &w1t, finite_diff(|v| loss(&x64, v, &b164, &w264, &b264), &w164, 1e-6)),
        ("d fc1.bias", &b1t, finite_diff(|v| loss(&x64, &w164, v, &w264, &b264), &b164, 1e-6)),
        ("d fc2.weight", &w2t, finite_diff(|v| loss(&x64, &w164, &b164, v, &b264), &w264, 1e-6)),
        ("d fc2.bias", &b2t, finite_diff(|v| loss(&x64, &w164, &b164, &w264, v), &b264, 1e-6)),
    ];
    for (what, tensor, fd) in checks {
        assert_close(what, &grads.get(tensor).unwrap().to_vec().unwrap(), &fd, 1e-4, 1e-4);
    }
}

#[test]
fn squeeze_excite_matches_torchvision_fixture() {
    let f = Fixture::load("squeeze_excite");
    let t = |k: &str| f.tensor(k).requires_grad_leaf();
    let (x, w1, b1, w2, b2) = (t("input"), t("fc1.weight"), t("fc1.bias"), t("fc2.weight"), t("fc2.bias"));
    assert_eq!(w1.dims(), &[8, 24, 1, 1], "torchvision stores fc1 as a 1×1 convolution");
    let y = squeeze_excite(&x, &w1, &b1, &w2, &b2).unwrap();
    assert_close("SqueezeExcitation output", &y.to_vec().unwrap(), &f.f64("output"), 1e-5, 1e-5);
    let grads = reduce::sum(&elementwise::mul(&y, &f.tensor("grad_output")).unwrap()).unwrap().backward().unwrap();
    for (key, tensor) in [
        ("grad_input", &x),
        ("grad_fc1.weight", &w1),
        ("grad_fc1.bias", &b1),
        ("grad_fc2.weight", &w2),
        ("grad_fc2.bias", &b2),
    ] {
        assert_close(
            &format!("SqueezeExcitation {key}"),
            &grads.get(tensor).unwrap().to_vec().unwrap(),
            &f.f64(key),
            1e-5,
            1e-4,
        );
    }
}
