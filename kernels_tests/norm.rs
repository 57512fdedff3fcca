//! Row-wise L2 norm and its gradient (finite, zero, at the zero vector).
//! Tolerance: a norm of ≤ 7 squares is a handful of f32 operations: rel L2 1e-6.

use relmobnet::ops::norm::{self, reference};
use relmobnet::ops::reduce;

use crate::common::*;

#[test]
fn l2norm_rows_forward_and_backward() {
    let mut rng = rng("l2norm");
    for &(rows, cols) in &[(1usize, 1usize), (5, 3), (67, 4), (130, 7)] {
        let mut x = rng.uniform_vec(rows * cols, -2.0, 2.0);
        // One all-zero row: its norm is 0 and its gradient must be 0, not NaN.
        for c in 0..cols {
            x[(rows / 2) * cols + c] = 0.0;
        }
        let g = rng.uniform_vec(rows, -1.0, 1.0);
        let xt = upload(&x, &[rows, cols]).requires_grad_leaf();
        let n = norm::l2norm_rows(&xt).unwrap();
        let want = reference::l2norm_rows(&f64s(&x), rows, cols);
        assert_close(&format!("l2norm {rows}x{cols}"), &n.to_vec().unwrap(), &want, 1e-6, 1e-6);
        let loss = reduce::sum(&relmobnet::ops::elementwise::mul(&n, &upload(&g, &[rows])).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let mut dx = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                dx.push(if want[r] > 0.0 { g[r] as f64 * x[r * cols + c] as f64 / want[r] } else { 0.0 });
            }
        }
        assert_close("d l2norm", &grads.get(&xt).unwrap().to_vec().unwrap(), &dx, 1e-6, 1e-6);
        // The analytic gradient agrees with finite differences of the reference (nonzero rows).
        let x64 = f64s(&x);
        let g64 = f64s(&g);
        let f = |xv: &[f64]| reference::l2norm_rows(xv, rows, cols).iter().zip(&g64).map(|(a, b)| a * b).sum::<f64>();
        let fd = finite_diff(f, &x64, 1e-6);
        for r in (0..rows).filter(|&r| want[r] > 0.0) {
            assert_close_f64("fd d l2norm", &fd[r * cols..(r + 1) * cols], &dx[r * cols..(r + 1) * cols], 1e-6);
        }
    }
}
