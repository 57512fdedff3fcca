//! GEMM (naive and tiled, all transpose combinations, batched, bias, accumulate), matmul and
//! linear with their gradients. Tolerance: each output is a K-term f32 dot product of
//! random-sign terms in [-1, 1]; its rounding error grows like √K·2⁻²⁴ (worst case K·2⁻²⁴)
//! relative to the terms. For K ≤ 150 we allow rel L2 2e-6 and max abs 1e-4 (outputs up
//! to ≈10); for larger K, `dot_tolerance` scales the limit with K.

mod linear;

use relmobnet::ops::elementwise::FusedActivation;
use relmobnet::ops::matmul::nchw::{self as matmul_nchw, PlaneTile};
use relmobnet::ops::matmul::{self, reference, Bias, Gemm, GemmKernel};
use relmobnet::ops::reduce;
use relmobnet::Tensor;

use crate::common::*;

/// (m, n, k): odd sizes for the scalar kernels, and multiples of 4 (with ragged tiles) that
/// take the vec4 kernel when A is K-major, on each workgroup shape `tile_shape` picks
/// (8 × 8 thread columns × rows: 24×36; 16 × 4: 68×132; 32 × 2: 16×1028; 64 × 1: 40×2000).
const SHAPES: &[(usize, usize, usize)] = &[
    (1, 1, 1),
    (7, 13, 5),
    (65, 67, 33),
    (130, 9, 70),
    (3, 150, 129),
    (4, 4, 1),
    (68, 132, 7),
    (8, 260, 65),
    (132, 20, 3),
    (24, 36, 17),
    (16, 1028, 9),
    (40, 2000, 6),
];
const KERNELS: [GemmKernel; 3] = [GemmKernel::Naive, GemmKernel::TiledScalar, GemmKernel::Tiled];
/// The two load paths of the vec4 kernel, run where its layout applies (`Tiled` picks one).
const VEC4_LOADS: [GemmKernel; 2] = [GemmKernel::TiledBuffers, GemmKernel::TiledTexels];

/// The kernels to run on a problem: all three, and both vec4 load paths where they apply.
fn kernels_for(vec4: bool) -> Vec<GemmKernel> {
    let extra: &[GemmKernel] = if vec4 { &VEC4_LOADS } else { &[] };
    KERNELS.iter().chain(extra).copied().collect()
}

#[test]
fn gemm_variants_match_reference() {
    let mut rng = rng("gemm_variants");
    for &(m, n, k) in SHAPES {
        for (trans_a, trans_b) in [(false, false), (true, false), (false, true), (true, true)] {
            let a = rng.uniform_vec(m * k, -1.0, 1.0);
            let b = rng.uniform_vec(k * n, -1.0, 1.0);
            let want = reference::gemm(&f64s(&a), &f64s(&b), m, n, k, trans_a, trans_b);
            let (at, bt) = (upload(&a, &[m * k]), upload(&b, &[k * n]));
            let fast = Gemm::new(m, n, k, trans_a, trans_b).vec4_compatible(&at, &bt, &at);
            assert_eq!(fast, trans_a && !trans_b && m % 4 == 0 && n % 4 == 0, "vec4 path selection for {m}x{n}x{k}");
            for which in kernels_for(fast) {
                let c = Tensor::full(gpu(), [m * n], f32::NAN).unwrap();
                Gemm::new(m, n, k, trans_a, trans_b).run(&at, &bt, Bias::None, &c, false, which).unwrap();
                assert_close(
                    &format!("{which:?} {m}x{n}x{k} tA={trans_a} tB={trans_b}"),
                    &c.to_vec().unwrap(),
                    &want,
                    2e-6,
                    1e-4,
                );
            }
        }
    }
}

#[test]
fn gemm_batched_with_bias_and_accumulate() {
    let mut rng = rng("gemm_batched");
    for (m, n, k, batch, trans_a) in [(19, 71, 23, 3, false), (20, 72, 23, 3, true)] {
        batched_case(&mut rng, m, n, k, batch, trans_a);
    }
}

fn batched_case(rng: &mut relmobnet::rng::Rng, m: usize, n: usize, k: usize, batch: usize, trans_a: bool) {
    // A shared by all batches (stride 0), as a convolution weight; B and C per batch.
    let a = rng.uniform_vec(m * k, -1.0, 1.0);
    let b = rng.uniform_vec(batch * k * n, -1.0, 1.0);
    let bias_row = rng.uniform_vec(m, -1.0, 1.0);
    let bias_col = rng.uniform_vec(n, -1.0, 1.0);
    let start = rng.uniform_vec(batch * m * n, -1.0, 1.0);
    let (at, bt) = (upload(&a, &[m * k]), upload(&b, &[batch * k * n]));
    let (brt, bct) = (upload(&bias_row, &[m]), upload(&bias_col, &[n]));
    let g = Gemm {
        m,
        n,
        k,
        batch,
        trans_a,
        trans_b: false,
        a_batch_stride: 0,
        b_batch_stride: k * n,
        c_batch_stride: m * n,
        sum_batches: false,
        act: FusedActivation::None,
    };
    for which in kernels_for(g.vec4_compatible(&at, &bt, &at)) {
        for (mode, bias) in [(1, Bias::PerColumn(&bct)), (2, Bias::PerRow(&brt))] {
            let c = upload(&start, &[batch * m * n]);
            g.run(&at, &bt, bias, &c, true, which).unwrap();
            let mut want = Vec::new();
            for bi in 0..batch {
                let prod = reference::gemm(&f64s(&a), &f64s(&b[bi * k * n..(bi + 1) * k * n]), m, n, k, trans_a, false);
                for i in 0..m {
                    for j in 0..n {
                        let bias = if mode == 1 { bias_col[j] } else { bias_row[i] } as f64;
                        want.push(prod[i * n + j] + bias + start[(bi * m + i) * n + j] as f64);
                    }
                }
            }
            let label = format!("{which:?} batched {m}x{n}x{k} tA={trans_a} bias mode {mode}");
            assert_close(&label, &c.to_vec().unwrap(), &want, 2e-6, 1e-4);
        }
    }
}

#[test]
fn gemm_summed_over_batches() {
    // The pointwise-convolution weight gradient: dW = Σ_n G[n]·X[n]ᵀ with G [M, K], X [N', K].
    let mut rng = rng("gemm_sum_batches");
    for &(m, n, k, batch) in &[(5usize, 7usize, 9usize, 3usize), (72, 24, 130, 4)] {
        let a = rng.uniform_vec(batch * m * k, -1.0, 1.0);
        let b = rng.uniform_vec(batch * n * k, -1.0, 1.0);
        let start = rng.uniform_vec(m * n, -1.0, 1.0);
        let (at, bt) = (upload(&a, &[batch * m * k]), upload(&b, &[batch * n * k]));
        let mut want: Vec<f64> = start.iter().map(|&v| v as f64).collect();
        for bi in 0..batch {
            let prod = reference::gemm(
                &f64s(&a[bi * m * k..(bi + 1) * m * k]),
                &f64s(&b[bi * n * k..(bi + 1) * n * k]),
                m,
                n,
                k,
                false,
                true,
            );
            for (w, p) in want.iter_mut().zip(prod) {
                *w += p;
            }
        }
        let g = Gemm {
            m,
            n,
            k,
            batch,
            trans_a: false,
            trans_b: true,
            a_batch_stride: m * k,
            b_batch_stride: n * k,
            c_batch_stride: 0,
            sum_batches: true,
            act: FusedActivation::None,
        };
        for which in KERNELS {
            let c = upload(&start, &[m * n]);
            g.run(&at, &bt, Bias::None, &c, true, which).unwrap();
            assert_close(
                &format!("{which:?} summed {m}x{n}x{k}x{batch}"),
                &c.to_vec().unwrap(),
                &want,
                dot_tolerance(k * batch),
                1e-4,
            );
        }
    }
}

#[test]
fn gemm_rejects_operands_too_small() {
    let a = upload(&[0.0; 6], &[2, 3]);
    let c = upload(&[0.0; 4], &[2, 2]);
    let e =
        Gemm::new(2, 2, 4, false, false).run(&a, &a, Bias::None, &c, false, GemmKernel::Tiled).unwrap_err().to_string();
    assert!(e.contains("[2, 3]"), "{e}");
}

#[test]
fn fused_activation_refuses_to_accumulate() {
    // act(C + A·B) is not C + act(A·B): both launchers refuse the combination.
    let (a, c) = (upload(&[0.5; 16], &[4, 4]), upload(&[0.0; 16], &[4, 4]));
    let relu = FusedActivation::Relu;
    let g = Gemm::new(4, 4, 4, true, false);
    let e = g.with_activation(relu).run(&a, &a, Bias::None, &c, true, GemmKernel::Tiled).unwrap_err().to_string();
    assert!(e.contains("cannot accumulate"), "{e}");
    g.with_activation(relu).run(&a, &a, Bias::None, &c, false, GemmKernel::Tiled).unwrap();
    let e = matmul_nchw::PlanesGemm { m: 4, k: 4, plane: 4, images: 1, act: relu, tile: PlaneTile::Auto }
        .run(&a, &a, None, &c, true, GemmKernel::Tiled)
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot accumulate"), "{e}");
}

#[test]
fn matmul_forward_and_gradients() {
    let mut rng = rng("matmul_grad");
    for &(m, n, k) in &[(1usize, 1usize, 1usize), (9, 70, 13), (66, 5, 65)] {
        let a = rng.uniform_vec(m * k, -1.0, 1.0);
        let b = rng.uniform_vec(k * n, -1.0, 1.0);
        let w = rng.uniform_vec(m * n, -1.0, 1.0);
        let at = upload(&a, &[m, k]).requires_grad_leaf();
        let bt = upload(&b, &[k, n]).requires_grad_leaf();
        let c = matmul::matmul(&at, &bt).unwrap();
        assert_close(
            "matmul",
            &c.to_vec().unwrap(),
            &reference::gemm(&f64s(&a), &f64s(&b), m, n, k, false, false),
            2e-6,
            1e-4,
        );
        // loss = Σ w ∘ (A·B): dA = W·Bᵀ, dB = Aᵀ·W.
        let wt = upload(&w, &[m, n]);
        let loss = reduce::sum(&relmobnet::ops::elementwise::mul(&c, &wt).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let da = reference::gemm(&f64s(&w), &f64s(&b), m, k, n, false, true);
        let db = reference::gemm(&f64s(&a), &f64s(&w), k, n, m, true, false);
        assert_close("dA", &grads.get(&at).unwrap().to_vec().unwrap(), &da, 2e-6, 1e-4);
        assert_close("dB", &grads.get(&bt).unwrap().to_vec().unwrap(), &db, 2e-6, 1e-4);
    }
}

#[test]
fn gemm_planes_reads_and_writes_nchw_in_place() {
    // C[img] = A_kmajorᵀ·B[img] (+ bias per row) (+ C) for B [images, K, plane] and
    // C [images, M, plane]: planes that are and are not multiples of 4 (column groups then
    // span two images), M not a multiple of 8 (partial thread rows) and columns that do not
    // fill the last tile; the texel kernel with both thread tiles (8 × 16 and 16 × 8: M not a
    // multiple of 16 either). Output poisoned with NaN where not accumulating.
    let mut rng = rng("gemm_planes");
    for &(m, k, plane, images) in &[
        (4usize, 1usize, 1usize, 1usize),
        (12, 7, 18, 3),
        (12, 8, 18, 3),
        (20, 33, 66, 5),
        (20, 34, 66, 5),
        (24, 6, 510, 2),
        (64, 9, 13, 7),
        (40, 16, 264, 2),
        (8, 5, 20, 3),
        // 40 rows over 128 column tiles: one thread row of 64 columns per workgroup.
        (40, 5, 510, 4),
        (40, 3, 68, 30),
    ] {
        let a = rng.uniform_vec(k * m, -1.0, 1.0);
        let b = rng.uniform_vec(images * k * plane, -1.0, 1.0);
        let bias = rng.uniform_vec(m, -1.0, 1.0);
        let start = rng.uniform_vec(images * m * plane, -1.0, 1.0);
        let (at, bt, biast) = (upload(&a, &[k, m]), upload(&b, &[images, k, plane]), upload(&bias, &[m]));
        let kernels = [
            (GemmKernel::TiledBuffers, PlaneTile::Auto),
            (GemmKernel::TiledTexels, PlaneTile::Wide),
            (GemmKernel::TiledTexels, PlaneTile::Tall),
        ];
        for ((which, tile), (with_bias, accumulate)) in
            kernels.into_iter().flat_map(|w| [(false, false), (true, false), (false, true)].map(|c| (w, c)))
        {
            let c = if accumulate {
                upload(&start, &[images, m, plane])
            } else {
                Tensor::full(gpu(), [images, m, plane], f32::NAN).unwrap()
            };
            matmul_nchw::PlanesGemm { m, k, plane, images, act: FusedActivation::None, tile }
                .run(&at, &bt, with_bias.then_some(&biast), &c, accumulate, which)
                .unwrap();
            let mut want = Vec::with_capacity(images * m * plane);
            for img in 0..images {
                let bi = &b[img * k * plane..(img + 1) * k * plane];
                let prod = reference::gemm(&f64s(&a), &f64s(bi), m, plane, k, true, false);
                for i in 0..m {
                    for j in 0..plane {
                        let mut v = prod[i * plane + j];
                        if with_bias {
                            v += bias[i] as f64;
                        }
                        if accumulate {
                            v += start[(img * m + i) * plane + j] as f64;
                        }
                        want.push(v);
                    }
                }
            }
            let label = format!(
                "gemm_planes {which:?} {tile:?} m={m} k={k} plane={plane} images={images} bias={with_bias} acc={accumulate}"
            );
            assert_close(&label, &c.to_vec().unwrap(), &want, 2e-6, 1e-4);
        }
    }
    // M must be a multiple of 4 (vec4 loads of A): a clear error, not a wrong result.
    let e =
        matmul_nchw::PlanesGemm { m: 3, k: 2, plane: 4, images: 1, act: FusedActivation::None, tile: PlaneTile::Auto }
            .run(
                &upload(&[0.0; 6], &[2, 3]),
                &upload(&[0.0; 4], &[1, 2, 2]),
                None,
                &upload(&[0.0; 12], &[1, 3, 4]),
                false,
                GemmKernel::Tiled,
            )
            .unwrap_err();
    assert!(e.to_string().contains("multiple of 4"), "{e}");
}

#[test]
fn texel_mirrors_are_reused_until_their_buffer_is_written() {
    // A private device (the shared one's counters move with other tests): a mirrored range
    // is copied once, read again without a copy, copied again after a kernel writes its
    // buffer or after a submit; every product stays right.
    let gpu = relmobnet::Gpu::new().unwrap();
    gpu.set_texels(true).unwrap();
    let mut rng = rng("texel_mirror_reuse");
    let (m, n, k) = (8, 12, 5);
    let put = |v: &[f32]| Tensor::from_slice(&gpu, v, [v.len()]).unwrap();
    let (a, b, a2) =
        (rng.uniform_vec(k * m, -1.0, 1.0), rng.uniform_vec(k * n, -1.0, 1.0), rng.uniform_vec(m * k, -1.0, 1.0));
    let (at, bt, a2t) = (put(&a), put(&b), put(&a2));
    let g = Gemm::new(m, n, k, true, false);
    let copies = || gpu.recorder_stats().copies;
    let product = |c: &Tensor| g.run(&at, &bt, Bias::None, c, false, GemmKernel::TiledTexels).unwrap();
    let start = copies();
    let c1 = Tensor::zeros(&gpu, [m * n]).unwrap();
    product(&c1);
    assert_eq!(copies() - start, 2, "A and B mirrored");
    let c2 = Tensor::zeros(&gpu, [m * n]).unwrap();
    product(&c2);
    assert_eq!(copies() - start, 2, "both mirrors reused");
    // B += A2ᵀ·C1 ([k, n] = [m, k]ᵀ·[m, n]) through storage buffers: B's buffer is written.
    Gemm::new(k, n, m, true, false).run(&a2t, &c1, Bias::None, &bt, true, GemmKernel::TiledBuffers).unwrap();
    let c3 = Tensor::zeros(&gpu, [m * n]).unwrap();
    product(&c3);
    assert_eq!(copies() - start, 3, "only B copied again");
    let b_new = bt.to_vec().unwrap(); // submits
                                      // K = 5 terms of [−1, 1] (B's new values up to ≈ 10): a few ulp of the result, as the
                                      // GEMM tests' K ≤ 150 limits (rel L2 2e-6) with the max abs scaled to these small sums.
    let want = reference::gemm(&f64s(&a), &f64s(&b), m, n, k, true, false);
    let want_new = reference::gemm(&f64s(&a), &f64s(&b_new), m, n, k, true, false);
    assert_close("first product", &c1.to_vec().unwrap(), &want, 2e-6, 1e-5);
    assert_close("mirrors reused", &c2.to_vec().unwrap(), &want, 2e-6, 1e-5);
    assert_close("B re-mirrored", &c3.to_vec().unwrap(), &want_new, 2e-6, 1e-5);
    let before = copies();
    let c4 = Tensor::zeros(&gpu, [m * n]).unwrap();
    product(&c4);
    assert_eq!(copies() - before, 2, "a submit forgets every mirror");
    assert_close("after the submit", &c4.to_vec().unwrap(), &want_new, 2e-6, 1e-5);
}

/// The NT-dot kernel's two-step loop (each accumulator written once per two k steps) against
/// the one-step loop it replaced and an f64 reference: the same bits (the sums run in the same
/// order), on partials poisoned with NaN first, with chunks of an odd number of vec4 steps
/// (the two-step loop's remainder), several batches, and a linear layer's one chunk with a
/// bias; through texel mirrors and storage buffers.
#[test]
fn nt_dot_two_step_loop_gives_the_one_step_bits() {
    let mut rng = rng("nt_dot_two_steps");
    // (m, n, k, batch, chunk): 5 + 4 vec4 steps per chunk; one step; 481 in one chunk.
    let cases = [(8usize, 12usize, 36usize, 3usize, 20usize), (4, 4, 4, 1, 4), (12, 8, 1924, 1, 1924)];
    on_both_load_paths(|| {
        for &(m, n, k, batch, chunk) in &cases {
            let a = rng.uniform_vec(batch * m * k, -1.0, 1.0);
            let b = rng.uniform_vec(batch * n * k, -1.0, 1.0);
            let bias = (chunk >= k).then(|| rng.uniform_vec(n, -1.0, 1.0));
            let chunks = k.div_ceil(chunk);
            let mut outs = Vec::new();
            for two_steps in [false, true] {
                let product = matmul_nchw::NtDot {
                    m,
                    n,
                    k,
                    batch,
                    a_batch_stride: m * k,
                    b_batch_stride: n * k,
                    chunk,
                    two_steps,
                };
                let partials = upload(&vec![f32::NAN; batch * chunks * m * n], &[batch * chunks * m * n]);
                let bias_t = bias.as_ref().map(|v| upload(v, &[n]));
                let count = product
                    .run(
                        &upload(&a, &[a.len()]),
                        &upload(&b, &[b.len()]),
                        bias_t.as_ref(),
                        &partials,
                        GemmKernel::Tiled,
                    )
                    .unwrap();
                assert_eq!(count, batch * chunks);
                outs.push(partials.to_vec().unwrap());
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&outs[0]), bits(&outs[1]), "{m}x{n}x{k}, batch {batch}, chunk {chunk}: the loops differ");
            let mut want = vec![0.0f64; batch * chunks * m * n];
            for (p, out) in want.chunks_mut(m * n).enumerate() {
                let (bi, j) = (p / chunks, p % chunks);
                for (r, c) in (0..m).flat_map(|r| (0..n).map(move |c| (r, c))) {
                    let ks = j * chunk..((j + 1) * chunk).min(k);
                    let dot: f64 = ks.map(|kk| a[(bi * m + r) * k + kk] as f64 * b[(bi * n + c) * k + kk] as f64).sum();
                    out[r * n + c] = dot + bias.as_ref().map_or(0.0, |v| v[c] as f64);
                }
            }
            // Each partial sums `chunk` f32 products: the suite's dot-product bound (dot_tolerance),
            // and 1e-4 absolute for partials near zero, as the other GEMM tests take.
            assert_close(
                &format!("nt_dot {m}x{n}x{k} batch {batch} chunk {chunk}"),
                &outs[1],
                &want,
                dot_tolerance(chunk),
                1e-4,
            );
        }
    });
}
