//! Adam against the f64 PyTorch-semantics reference, over several steps, with and without
//! weight decay. Gradients are O(1), so each step is a few f32 operations per element; after
//! 5 steps parameters agree within rel L2 1e-6 (the reference itself is checked against
//! PyTorch's fixtures once the fixtures land).

use relmobnet::autograd::Grads;
use relmobnet::ops::{elementwise, reduce};
use relmobnet::optim::{reference, Adam, AdamConfig};

use crate::common::*;

#[test]
fn adam_matches_reference_over_several_steps() {
    let mut rng = rng("adam");
    for &n in &[1usize, 63, 65, 1000] {
        for wd in [0.0, 0.01] {
            let config = AdamConfig { weight_decay: wd, ..AdamConfig::default() };
            let p0 = rng.uniform_vec(n, -1.0, 1.0);
            let p = upload(&p0, &[n]).requires_grad_leaf();
            let mut adam = Adam::new(config).unwrap();
            let (mut pr, mut m, mut v) = (f64s(&p0), vec![0.0; n], vec![0.0; n]);
            for step in 1..=5u64 {
                let g = rng.normal_vec(n, 1.0);
                let w = upload(&g, &[n]);
                // loss = Σ g ∘ p, so dL/dp = g exactly.
                let loss = reduce::sum(&elementwise::mul(&p, &w).unwrap()).unwrap();
                let grads: Grads = loss.backward().unwrap();
                adam.step(&[&p], &grads).unwrap();
                reference::adam_step(&config, step, &mut pr, &f64s(&g), &mut m, &mut v);
            }
            assert_close(&format!("adam n={n} wd={wd}"), &p.to_vec().unwrap(), &pr, 1e-6, 1e-6);
            let state = adam.state(&p).unwrap();
            // The moments are sums of O(1) terms that may cancel to near zero, so their relative
            // error is unbounded; a few ulp of the O(1) terms in absolute terms is the measure.
            assert_close("exp_avg", &state.exp_avg.to_vec().unwrap(), &m, f64::INFINITY, 1e-6);
            assert_close("exp_avg_sq", &state.exp_avg_sq.to_vec().unwrap(), &v, f64::INFINITY, 1e-6);
        }
    }
}

#[test]
fn adam_rejects_bad_hyperparameters() {
    assert!(Adam::new(AdamConfig { lr: -1.0, ..AdamConfig::default() }).is_err());
    assert!(Adam::new(AdamConfig { beta1: 1.0, ..AdamConfig::default() }).is_err());
}

#[test]
fn adam_matches_pytorch_on_pytorch_gradients() {
    // PyTorch's Adam applied to given gradients (including tiny, zero and large ones) for
    // three steps. The update is ≈ lr·sign-like for tiny gradients, so compare parameters
    // with an absolute tolerance of 1e-6 (lr = 1e-3: a 0.1 % error in one step's size).
    let f = crate::common::Fixture::load("adam");
    for wd in ["0.0", "0.01"] {
        let config = AdamConfig { weight_decay: wd.parse().unwrap(), ..AdamConfig::default() };
        let p = f.tensor(&format!("wd{wd}_param_0")).requires_grad_leaf();
        let mut adam = Adam::new(config).unwrap();
        for step in 1..=3 {
            let g = f.tensor(&format!("wd{wd}_grad_{step}"));
            let loss = reduce::sum(&elementwise::mul(&p, &g).unwrap()).unwrap();
            adam.step(&[&p], &loss.backward().unwrap()).unwrap();
            assert_close(
                &format!("Adam wd={wd} step {step}"),
                &p.to_vec().unwrap(),
                &f.f64(&format!("wd{wd}_param_{step}")),
                1e-6,
                1e-6,
            );
        }
    }
}

#[test]
fn adam_flags_exactly_the_tensors_whose_gradient_is_not_finite() {
    let mut rng = rng("adam_nonfinite");
    // 132 and 68 take the vec4 kernel (a NaN in the second lane of a vec4, an inf in the
    // third), 5 and 1 the scalar one.
    let sizes = [5usize, 132, 68, 1];
    let params: Vec<_> =
        sizes.iter().map(|&n| upload(&rng.uniform_vec(n, -1.0, 1.0), &[n]).requires_grad_leaf()).collect();
    let mut adam = Adam::new(AdamConfig::default()).unwrap();
    // Gradients dL/dp = w: tensor 1 gets a NaN deep inside, tensor 2 an inf in its last element.
    let mut step = |poison: &[(usize, usize, f32)]| {
        let mut loss = None;
        for (k, p) in params.iter().enumerate() {
            let mut g = rng.normal_vec(sizes[k], 1.0);
            for &(t, i, v) in poison {
                if t == k {
                    g[i] = v;
                }
            }
            let term = reduce::sum(&elementwise::mul(p, &upload(&g, &[sizes[k]])).unwrap()).unwrap();
            loss = Some(match loss {
                None => term,
                Some(l) => elementwise::add(&l, &term).unwrap(),
            });
        }
        let grads: Grads = loss.unwrap().backward().unwrap();
        let refs: Vec<_> = params.iter().collect();
        adam.step(&refs, &grads).unwrap();
        let bytes = adam.nonfinite_flags().unwrap().read_async().unwrap().wait().unwrap();
        Adam::nonfinite_indices(&bytes)
    };
    assert_eq!(step(&[]), Vec::<usize>::new(), "finite gradients raise no flag");
    assert_eq!(step(&[(1, 97, f32::NAN), (2, 66, f32::INFINITY)]), vec![1, 2]);
    assert_eq!(step(&[(0, 4, f32::NAN)]), vec![0], "the scalar kernel's flag");
    assert_eq!(step(&[(3, 0, f32::NEG_INFINITY)]), vec![3], "flags are cleared every step");
}

#[test]
fn the_vec4_update_gives_the_scalar_updates_bits() {
    // Both entry points do the same f32 operations per element, so parameters and moments
    // must agree bit for bit; sizes are multiples of 4 (the vec4 kernel's domain), odd in
    // vec4s, with weight decay on, over three steps from nonzero moments.
    use relmobnet::ops::adam::{update, AdamKernel, Update};
    let mut rng = rng("adam_vec4");
    let hyper = |step: i32, kernel| Update {
        beta2: 0.999,
        one_minus_beta1: 0.1,
        one_minus_beta2: 0.001,
        eps: 1e-8,
        weight_decay: 0.01,
        step_size: (1e-3 / (1.0 - 0.9f64.powi(step))) as f32,
        bias_correction2_sqrt: (1.0 - 0.999f64.powi(step)).sqrt() as f32,
        kernel,
    };
    for &n in &[4usize, 12, 1028, 4 * 257] {
        let (p0, m0, v0) = (rng.uniform_vec(n, -1.0, 1.0), rng.normal_vec(n, 0.1), rng.uniform_vec(n, 0.0, 0.01));
        let state = |kernel: AdamKernel, grads: &[Vec<f32>]| {
            let (p, m, v) = (upload(&p0, &[n]), upload(&m0, &[n]), upload(&v0, &[n]));
            let status = upload(&[0.0], &[1]);
            gpu().profile_kernels(true).unwrap();
            for (k, g) in grads.iter().enumerate() {
                update(&hyper(k as i32 + 1, kernel), 0, &upload(g, &[n]), &p, &m, &v, &status).unwrap();
            }
            let ran: Vec<String> = gpu().profile_kernels(false).unwrap().into_iter().map(|r| r.0).collect();
            let bits = |t: &relmobnet::Tensor| t.to_vec().unwrap().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            (ran, [bits(&p), bits(&m), bits(&v)])
        };
        let grads: Vec<Vec<f32>> = (0..3).map(|_| rng.normal_vec(n, 1.0)).collect();
        let (ran_scalar, scalar) = state(AdamKernel::Scalar, &grads);
        let (ran_auto, auto) = state(AdamKernel::Auto, &grads);
        assert_eq!(ran_scalar, ["adam::step"], "n={n}");
        assert_eq!(ran_auto, ["adam::step4"], "n={n}: the vec4 kernel did not run");
        for (name, (a, b)) in ["param", "exp_avg", "exp_avg_sq"].iter().zip(scalar.iter().zip(&auto)) {
            let first = a.iter().zip(b).position(|(x, y)| x != y);
            assert!(first.is_none(), "n={n}: {name} differs first at {first:?}");
        }
    }
}
