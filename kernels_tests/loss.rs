//! The RelMobNet loss Σ (‖t̂ − t‖ + ‖q̂ − q‖) and its gradient, finite at zero distance.
//! Tolerance: a few f32 operations per pair and a sum over ≤ 67 pairs: rel L2 1e-6.

use relmobnet::ops::loss::{self, reference};

use crate::common::*;

#[test]
fn pose_loss_forward_and_gradient() {
    let mut rng = rng("pose_loss");
    for &batch in &[1usize, 5, 67] {
        let mut t_hat = rng.uniform_vec(batch * 3, -3.0, 3.0);
        let mut q_hat = rng.uniform_vec(batch * 4, -1.0, 1.0);
        let t = rng.uniform_vec(batch * 3, -3.0, 3.0);
        let q = rng.uniform_vec(batch * 4, -1.0, 1.0);
        // Pair 0 is predicted exactly: distance 0, gradient must be 0 (finite).
        t_hat[..3].copy_from_slice(&t[..3]);
        q_hat[..4].copy_from_slice(&q[..4]);
        let th = upload(&t_hat, &[batch, 3]).requires_grad_leaf();
        let qh = upload(&q_hat, &[batch, 4]).requires_grad_leaf();
        let (tt, qt) = (upload(&t, &[batch, 3]), upload(&q, &[batch, 4]));
        let d = loss::pose_distances(&th, &qh, &tt, &qt).unwrap();
        let want_d = reference::pose_distances(&f64s(&t_hat), &f64s(&q_hat), &f64s(&t), &f64s(&q), batch);
        assert_close(
            "pose distances",
            &d.to_vec().unwrap(),
            &want_d.iter().flatten().copied().collect::<Vec<_>>(),
            1e-6,
            1e-5,
        );
        let l = loss::pose_loss(&th, &qh, &tt, &qt).unwrap();
        let want_l = reference::pose_loss(&f64s(&t_hat), &f64s(&q_hat), &f64s(&t), &f64s(&q), batch);
        // The sum of up to 134 terms of magnitude ≤ 10: a few ulp of the total.
        assert_close("pose loss", &l.to_vec().unwrap(), &[want_l], 1e-6, 2e-6 * want_l.max(1.0));

        let grads = l.backward().unwrap();
        let (t64, q64, th64, qh64) = (f64s(&t), f64s(&q), f64s(&t_hat), f64s(&q_hat));
        let mut gt = Vec::new();
        let mut gq = Vec::new();
        for i in 0..batch {
            for c in 0..3 {
                gt.push(if want_d[i][0] > 0.0 { (th64[3 * i + c] - t64[3 * i + c]) / want_d[i][0] } else { 0.0 });
            }
            for c in 0..4 {
                gq.push(if want_d[i][1] > 0.0 { (qh64[4 * i + c] - q64[4 * i + c]) / want_d[i][1] } else { 0.0 });
            }
        }
        assert_close("d loss / d t_hat", &grads.get(&th).unwrap().to_vec().unwrap(), &gt, 1e-6, 1e-5);
        assert_close("d loss / d q_hat", &grads.get(&qh).unwrap().to_vec().unwrap(), &gq, 1e-6, 1e-5);
        // Finite differences of the reference, for the pairs away from zero distance.
        let fd = finite_diff(|v| reference::pose_loss(v, &qh64, &t64, &q64, batch), &th64, 1e-6);
        assert_close_f64("fd d t_hat", &fd[3..], &gt[3..], 1e-6);
    }
}

#[test]
fn pose_loss_rejects_bad_shapes() {
    let a = upload(&[0.0; 6], &[2, 3]);
    let q = upload(&[0.0; 6], &[2, 3]);
    let e = loss::pose_loss(&a, &q, &a, &q).unwrap_err().to_string();
    assert!(e.contains("[2, 3]") && e.contains("[2, 4]"), "{e}");
}
