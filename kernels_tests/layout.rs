//! Concatenation along dimension 1 (features and NCHW channels) and its backward; the
//! transposes and the axis swap used inside the convolutions.
//! Pure copies: results must be exact.

use relmobnet::ops::{elementwise, layout, reduce};

use crate::common::*;

#[test]
fn concat_features_and_channels_forward_and_backward() {
    let mut rng = rng("concat");
    for (sa, sb) in [
        (vec![1usize, 1usize], vec![1usize, 2usize]),
        (vec![3, 960], vec![3, 960]),
        (vec![2, 3, 5, 7], vec![2, 1, 5, 7]),
        (vec![65, 7], vec![65, 3]),
    ] {
        let a = rng.uniform_vec(sa.iter().product(), -1.0, 1.0);
        let b = rng.uniform_vec(sb.iter().product(), -1.0, 1.0);
        let at = upload(&a, &sa).requires_grad_leaf();
        let bt = upload(&b, &sb).requires_grad_leaf();
        let c = layout::concat(&[&at, &bt]).unwrap();
        let outer = sa[0];
        let (pa, pb) = (a.len() / outer, b.len() / outer);
        let mut want = Vec::new();
        for o in 0..outer {
            want.extend(a[o * pa..(o + 1) * pa].iter().map(|&v| v as f64));
            want.extend(b[o * pb..(o + 1) * pb].iter().map(|&v| v as f64));
        }
        assert_eq!(c.dims()[1], sa[1] + sb[1]);
        assert_close("concat", &c.to_vec().unwrap(), &want, 0.0, 0.0);
        // loss = Σ w ∘ concat(a, b): the gradients are the matching slices of w.
        let w = rng.uniform_vec(c.numel(), -1.0, 1.0);
        let loss = reduce::sum(&elementwise::mul(&c, &upload(&w, c.dims())).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let (mut da, mut db) = (Vec::new(), Vec::new());
        for o in 0..outer {
            let row = &w[o * (pa + pb)..(o + 1) * (pa + pb)];
            da.extend(row[..pa].iter().map(|&v| v as f64));
            db.extend(row[pa..].iter().map(|&v| v as f64));
        }
        assert_close("d concat a", &grads.get(&at).unwrap().to_vec().unwrap(), &da, 0.0, 0.0);
        assert_close("d concat b", &grads.get(&bt).unwrap().to_vec().unwrap(), &db, 0.0, 0.0);
    }
}

#[test]
fn concat_rejects_mismatched_shapes() {
    let a = upload(&[0.0; 6], &[2, 3]);
    let b = upload(&[0.0; 6], &[3, 2]);
    let e = layout::concat(&[&a, &b]).unwrap_err().to_string();
    assert!(e.contains("[2, 3]") && e.contains("[3, 2]"), "{e}");
}

#[test]
fn transpose_matches_reference() {
    let mut rng = rng("transpose");
    for &(r, c) in &[(1usize, 1usize), (3, 7), (65, 130), (960, 5)] {
        let x = rng.uniform_vec(r * c, -1.0, 1.0);
        let t = layout::transpose2d(&upload(&x, &[r, c])).unwrap();
        assert_eq!(t.dims(), &[c, r]);
        let want: Vec<f64> = (0..c * r).map(|e| x[(e % r) * c + e / r] as f64).collect();
        assert_close("transpose", &t.to_vec().unwrap(), &want, 0.0, 0.0);
    }
}

#[test]
fn batched_transpose_and_axis_swap_match_reference() {
    // The test GPU poisons new outputs with NaN, so an unwritten element fails.
    let mut rng = rng("transpose_batched");
    // Rows a multiple of 4 (16×160×18, 3×8×5) take the vec4 kernel under Auto.
    for &(b, r, c) in &[(1usize, 1usize, 1usize), (3, 7, 5), (16, 160, 18), (2, 13, 66), (3, 8, 5)] {
        let x = rng.uniform_vec(b * r * c, -1.0, 1.0);
        let xt = upload(&x, &[b, r, c]);
        let want: Vec<f64> = (0..b * c * r)
            .map(|e| (e / (c * r), (e / r) % c, e % r))
            .map(|(bi, j, i)| x[(bi * r + i) * c + j] as f64)
            .collect();
        for kernel in [layout::TransposeKernel::Auto, layout::TransposeKernel::Scalar] {
            let t = layout::transpose_batched_with(&xt, b, r, c, kernel).unwrap();
            assert_eq!(t.dims(), &[b * c, r]);
            let label = format!("transpose_batched {b}x{r}x{c} {kernel:?}");
            assert_close(&label, &t.to_vec().unwrap(), &want, 0.0, 0.0);
        }
        let s = layout::swap01(&xt, b, r, c, &[r, b, c]).unwrap();
        let want: Vec<f64> = (0..b * r * c)
            .map(|e| (e / (b * c), (e / c) % b, e % c))
            .map(|(i, bi, j)| x[(bi * r + i) * c + j] as f64)
            .collect();
        assert_close(&format!("swap01 {b}x{r}x{c}"), &s.to_vec().unwrap(), &want, 0.0, 0.0);
    }
}
