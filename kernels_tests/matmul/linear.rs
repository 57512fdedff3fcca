//! Linear layers (`ops::matmul::linear`): forward and gradients against the f64 reference and
//! finite differences, the NT-dot kernel on multiples of 4, the K-major form, and what each
//! refuses. Tolerance: as in the parent module (`dot_tolerance(K)` past K = 150).

use relmobnet::ops::matmul::{linear, reference};
use relmobnet::ops::reduce;
use relmobnet::Tensor;

use crate::common::*;

/// f64 loss Σ w ∘ linear(x) for the finite-difference check.
fn linear_loss(x: &[f64], wt: &[f64], b: &[f64], w: &[f64], batch: usize, fin: usize, fout: usize) -> f64 {
    reference::linear(x, wt, Some(b), batch, fin, fout).iter().zip(w).map(|(y, w)| y * w).sum()
}

#[test]
fn linear_forward_and_gradients_match_reference_and_finite_differences() {
    let mut rng = rng("linear");
    // Multiples of 4 (the squeeze-excite's 16 × 672 → 168, 4 × 12 → 8) take the NT-dot
    // kernel, through texel mirrors and storage buffers; the others the tiled GEMM.
    let shapes = [(1usize, 1usize, 1usize), (3, 7, 5), (16, 67, 129), (2, 1920, 4), (16, 672, 168), (4, 12, 8)];
    on_both_load_paths(|| linear_cases(&mut rng, &shapes));
}

fn linear_cases(rng: &mut relmobnet::rng::Rng, shapes: &[(usize, usize, usize)]) {
    for &(batch, fin, fout) in shapes {
        let x = rng.uniform_vec(batch * fin, -1.0, 1.0);
        let wt = rng.uniform_vec(fout * fin, -0.5, 0.5);
        let b = rng.uniform_vec(fout, -1.0, 1.0);
        let w = rng.uniform_vec(batch * fout, -1.0, 1.0);
        let xt = upload(&x, &[batch, fin]).requires_grad_leaf();
        let wtt = upload(&wt, &[fout, fin]).requires_grad_leaf();
        let bt = upload(&b, &[fout]).requires_grad_leaf();
        let y = linear::linear(&xt, &wtt, Some(&bt)).unwrap();
        let want = reference::linear(&f64s(&x), &f64s(&wt), Some(&f64s(&b)), batch, fin, fout);
        assert_close(&format!("linear {batch}x{fin}->{fout}"), &y.to_vec().unwrap(), &want, dot_tolerance(fin), 2e-4);

        let loss = reduce::sum(&relmobnet::ops::elementwise::mul(&y, &upload(&w, &[batch, fout])).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let (x64, wt64, b64, w64) = (f64s(&x), f64s(&wt), f64s(&b), f64s(&w));
        // Analytic f64 gradients.
        let dx = reference::gemm(&w64, &wt64, batch, fin, fout, false, false);
        let dwt = reference::gemm(&w64, &x64, fout, fin, batch, true, false);
        let db = relmobnet::ops::reduce::reference::sum_axis(&w64, 1, batch, fout);
        assert_close("linear dx", &grads.get(&xt).unwrap().to_vec().unwrap(), &dx, dot_tolerance(fout), 1e-4);
        assert_close("linear dW", &grads.get(&wtt).unwrap().to_vec().unwrap(), &dwt, dot_tolerance(batch), 1e-4);
        assert_close("linear db", &grads.get(&bt).unwrap().to_vec().unwrap(), &db, 2e-6, 1e-4);
        // The analytic references agree with finite differences (tiny case only).
        if batch * fin <= 21 {
            let fd_x = finite_diff(|xv| linear_loss(xv, &wt64, &b64, &w64, batch, fin, fout), &x64, 1e-6);
            assert_close_f64("fd dx", &fd_x, &dx, 1e-7);
            let fd_w = finite_diff(|wv| linear_loss(&x64, wv, &b64, &w64, batch, fin, fout), &wt64, 1e-6);
            assert_close_f64("fd dW", &fd_w, &dwt, 1e-7);
            let fd_b = finite_diff(|bv| linear_loss(&x64, &wt64, bv, &w64, batch, fin, fout), &b64, 1e-6);
            assert_close_f64("fd db", &fd_b, &db, 1e-7);
        }
    }
}

#[test]
fn linear_takes_the_nt_dot_kernel_on_multiples_of_4() {
    // On a device of its own, whose kernel profile shows which GEMM ran.
    let gpu = relmobnet::Gpu::new().unwrap();
    for ((batch, fin, fout), kernel) in [((16, 672, 168), "gemm_nt_dot"), ((3, 8, 4), "gemm_tiled_scalar")] {
        let x = Tensor::zeros(&gpu, [batch, fin]).unwrap();
        let w = Tensor::zeros(&gpu, [fout, fin]).unwrap();
        let b = Tensor::zeros(&gpu, [fout]).unwrap();
        gpu.profile_kernels(true).unwrap();
        linear::linear(&x, &w, Some(&b)).unwrap();
        let ran = gpu.profile_kernels(false).unwrap();
        assert!(
            ran.iter().all(|(k, _, _)| k.starts_with(&format!("matmul::{kernel}"))),
            "{batch}x{fin}->{fout}: {ran:?}"
        );
        assert!(!ran.is_empty(), "no kernel ran for {batch}x{fin}->{fout}");
    }
}

#[test]
fn linear_rejects_mismatched_features() {
    let x = upload(&[0.0; 6], &[2, 3]);
    let w = upload(&[0.0; 8], &[2, 4]);
    let e = linear::linear(&x, &w, None).unwrap_err().to_string();
    assert!(e.contains("[2, 3]") && e.contains("[2, 4]"), "{e}");
    let _ = reduce::sum(&x);
}

/// `linear_k_major` (xᵀ and Wᵀ stored K-major) against the f64 linear of the untransposed
/// operands, with its weight and bias gradients against the analytic f64 ones, outputs poisoned:
/// batches that are and are not multiples of 4 (the vec4 kernel and the scalar fallback), and
/// the head fit's [256, 1 920] → 128. Tolerances as `linear`'s (K = in for y, K = batch for dW).
#[test]
fn linear_k_major_matches_the_linear_reference_and_its_gradients() {
    let mut rng = rng("linear_k_major");
    for (batch, fin, fout) in [(1usize, 1usize, 1usize), (5, 9, 3), (12, 68, 8), (7, 16, 4), (256, 1920, 128)] {
        let x = rng.uniform_vec(batch * fin, 0.0, 1.0);
        let w = rng.uniform_vec(fout * fin, -0.5, 0.5);
        let b = rng.uniform_vec(fout, -1.0, 1.0);
        let g = rng.uniform_vec(batch * fout, -1.0, 1.0);
        let (x64, w64, g64) = (f64s(&x), f64s(&w), f64s(&g));
        let xt = upload(&x, &[batch, fin]);
        let x_t = upload(&f32s(&transpose(&x64, batch, fin)), &[fin, batch]);
        let w_t = upload(&f32s(&transpose(&w64, fout, fin)), &[fin, fout]).requires_grad_leaf();
        let bt = upload(&b, &[fout]).requires_grad_leaf();
        let y = linear::linear_k_major(&xt, &x_t, &w_t, Some(&bt)).unwrap();
        let want = reference::linear(&x64, &w64, Some(&f64s(&b)), batch, fin, fout);
        let what = format!("linear_k_major {batch}x{fin}->{fout}");
        assert_close(&what, &y.to_vec().unwrap(), &want, dot_tolerance(fin), 2e-4);
        let loss = reduce::sum(&relmobnet::ops::elementwise::mul(&y, &upload(&g, &[batch, fout])).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        // dWᵀ = xᵀ·g, db = Σ_rows g.
        let dw_t = reference::gemm(&x64, &g64, fin, fout, batch, true, false);
        let db = reduce::reference::sum_axis(&g64, 1, batch, fout);
        assert_close(
            &format!("{what} dWᵀ"),
            &grads.get(&w_t).unwrap().to_vec().unwrap(),
            &dw_t,
            dot_tolerance(batch),
            1e-4,
        );
        assert_close(
            &format!("{what} db"),
            &grads.get(&bt).unwrap().to_vec().unwrap(),
            &db,
            dot_tolerance(batch),
            1e-4,
        );
    }
}

/// `linear_k_major` refuses an input that asks for a gradient and a transposed input of
/// another shape, naming it.
#[test]
fn linear_k_major_refuses_what_it_cannot_do() {
    let x = upload(&[0.0; 6], &[2, 3]);
    let w_t = upload(&[0.0; 12], &[3, 4]);
    let e = linear::linear_k_major(&x, &upload(&[0.0; 6], &[2, 3]), &w_t, None).unwrap_err().to_string();
    assert!(e.contains("transposed input") && e.contains("[2, 3]"), "{e}");
    let x_t = upload(&[0.0; 6], &[3, 2]);
    let e = linear::linear_k_major(&x.requires_grad_leaf(), &x_t, &w_t, None).unwrap_err().to_string();
    assert!(e.contains("no gradient for its input"), "{e}");
    assert!(linear::linear_k_major(&x, &x_t, &w_t, None).is_ok());
}

/// `x` [rows, cols] transposed.
fn transpose(x: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    (0..cols * rows).map(|i| x[(i % rows) * cols + i / rows]).collect()
}

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}
