//! RelMobNet against torchvision's MobileNetV3-Large with the pose heads (fixtures from
//! tools/make_model_fixtures.py): state_dict names and shapes, eval-mode outputs and
//! features (rel L2 < 1e-4), train-mode outputs, loss, every parameter gradient and the
//! input gradients (rel L2 < 1e-3), and the running statistics after the step; plus the
//! siamese weight sharing. Both sides compute in f32; the gap is summation order, which
//! grows through ~50 layers but stays far below these limits.

use std::sync::atomic::Ordering;

use relmobnet::nn::{Mode, Module, RelMobNet, Slot};
use relmobnet::ops::{layout, loss, pool};
use relmobnet::Tensor;

use crate::common::*;

/// The fixture weights: the same formula as `fixture_value` in tools/make_model_fixtures.py.
fn fixture_value(index: usize, name: &str, shape: &[usize]) -> Vec<f32> {
    let n: usize = shape.iter().product();
    (0..n as u64)
        .map(|i| {
            let u = fixture_uniform(index, i);
            let v = if name.ends_with("running_mean") {
                0.1 * u
            } else if name.ends_with("running_var") {
                1.0 + 0.5 * u
            } else if shape.len() == 4 {
                u * 3f64.sqrt() * (2.0 / (shape[0] * shape[2] * shape[3]) as f64).sqrt()
            } else if shape.len() == 2 {
                u / (shape[1] as f64).sqrt()
            } else if name.starts_with("t_head") || name.starts_with("q_head") {
                0.05 * u
            } else if name.contains(".fc") {
                0.1 * u
            } else if name.ends_with("weight") {
                1.0 + 0.2 * u
            } else {
                0.1 * u
            };
            v as f32
        })
        .collect()
}

fn fixture_model() -> RelMobNet {
    let mut model = RelMobNet::new(gpu(), 1).unwrap();
    let mut index = 0;
    model.visit("", &mut |name, slot| {
        match slot {
            Slot::Param(t) => *t = upload(&fixture_value(index, &name, t.dims()), t.dims()).requires_grad_leaf(),
            Slot::Buffer(t) => *t = upload(&fixture_value(index, &name, t.dims()), t.dims()),
            Slot::Counter(c) => c.store(0, Ordering::Relaxed),
        }
        index += 1;
    });
    model
}

#[test]
fn state_dict_names_and_shapes_match_torchvision() {
    let want = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/kernels_tests/fixtures/relmobnet_state_dict.txt"
    ))
    .unwrap();
    let mut model = RelMobNet::new(gpu(), 1).unwrap();
    let mut got = String::new();
    model.visit("", &mut |name, slot| {
        let line = match slot {
            Slot::Param(t) | Slot::Buffer(t) => format!("{name} {:?} float32\n", t.dims()),
            Slot::Counter(_) => format!("{name} [] int64\n"),
        };
        got.push_str(&line);
    });
    for (i, (g, w)) in got.lines().zip(want.lines()).enumerate() {
        assert_eq!(g, w, "state_dict entry {i}");
    }
    assert_eq!(got.lines().count(), want.lines().count(), "number of state_dict entries");
}

fn check_fixture(name: &str, with_param_grads: bool) {
    let f = Fixture::load(name);
    let mut model = fixture_model();
    let (x1, x2) = (f.tensor("input1"), f.tensor("input2"));
    {
        let _g = relmobnet::autograd::no_grad();
        let out = model.forward(&x1, &x2, Mode::Eval).unwrap();
        assert_close(
            &format!("{name} eval features"),
            &out.features.to_vec().unwrap(),
            &f.f64("eval.features"),
            1e-4,
            1e-3,
        );
        assert_close(&format!("{name} eval t"), &out.translation.to_vec().unwrap(), &f.f64("eval.t"), 1e-4, 1e-3);
        assert_close(&format!("{name} eval q"), &out.rotation.to_vec().unwrap(), &f.f64("eval.q"), 1e-4, 1e-3);
    }
    let x1g = x1.requires_grad_leaf();
    let x2g = x2.requires_grad_leaf();
    let out = model.forward(&x1g, &x2g, Mode::Train).unwrap();
    assert_close(&format!("{name} train t"), &out.translation.to_vec().unwrap(), &f.f64("train.t"), 1e-3, 1e-2);
    assert_close(&format!("{name} train q"), &out.rotation.to_vec().unwrap(), &f.f64("train.q"), 1e-3, 1e-2);
    let l = loss::pose_loss(&out.translation, &out.rotation, &f.tensor("target_t"), &f.tensor("target_q")).unwrap();
    assert_close(&format!("{name} loss"), &l.to_vec().unwrap(), &f.f64("train.loss"), 1e-3, 1e-2);
    let grads = l.backward().unwrap();
    assert_close(
        &format!("{name} grad input1"),
        &grads.get(&x1g).unwrap().to_vec().unwrap(),
        &f.f64("grad.input1"),
        1e-3,
        1e-2,
    );
    assert_close(
        &format!("{name} grad input2"),
        &grads.get(&x2g).unwrap().to_vec().unwrap(),
        &f.f64("grad.input2"),
        1e-3,
        1e-2,
    );
    let mut checked = 0;
    let mut slots = Vec::new();
    model.visit("", &mut |n, slot| slots.push((n, slot)));
    for (n, slot) in slots {
        match slot {
            Slot::Param(t) if with_param_grads => {
                let g = grads.get(t).unwrap_or_else(|| panic!("{n} received no gradient"));
                // Gradients of near-zero magnitude (e.g. the last block's BN bias) are compared
                // against the unit floor of assert_close.
                assert_close(
                    &format!("{name} grad {n}"),
                    &g.to_vec().unwrap(),
                    &f.f64(&format!("grad.{n}")),
                    1e-3,
                    1e-2,
                );
                checked += 1;
            }
            Slot::Buffer(t) => {
                assert_close(
                    &format!("{name} {n} after the step"),
                    &t.to_vec().unwrap(),
                    &f.f64(&format!("after.{n}")),
                    1e-4,
                    1e-4,
                );
            }
            Slot::Counter(c) => assert_eq!(c.load(Ordering::Relaxed) as f32, f.values(&format!("after.{n}"))[0], "{n}"),
            _ => {}
        }
    }
    if with_param_grads {
        let in_fixture = f.keys().iter().filter(|k| k.starts_with("grad.") && !k.starts_with("grad.input")).count();
        assert_eq!(checked, in_fixture, "every parameter gradient of the fixture is compared");
        assert!(checked >= 170, "MobileNetV3-Large features and the heads have ~178 parameters, compared {checked}");
    }
}

#[test]
fn matches_torchvision_at_64x96() {
    check_fixture("relmobnet_64x96", true);
}

#[test]
fn matches_torchvision_at_odd_size_65x97() {
    check_fixture("relmobnet_65x97", false);
}

#[test]
fn both_images_share_one_set_of_weights() {
    // In eval mode the images do not interact through batch statistics, so the gradient of
    // a backbone weight is the sum of what image 1 and image 2 contribute on their own.
    let mut rng = rng("siamese_sharing");
    let model = fixture_model();
    // The fixtures' size: every model test that does not need a size of its own uses it, so
    // a fresh machine compiles the network's shape-specialised kernels for it once.
    let x1 = upload(&rng.uniform_vec(3 * 64 * 96, -1.0, 1.0), &[1, 3, 64, 96]);
    let x2 = upload(&rng.uniform_vec(3 * 64 * 96, -1.0, 1.0), &[1, 3, 64, 96]);
    let t = upload(&[0.3, -0.2, 0.9], &[1, 3]);
    let q = upload(&[0.9, 0.1, -0.3, 0.2], &[1, 4]);
    let weight = model.features.blocks[3].depthwise.conv.weight.clone();
    let pooled = |x: &Tensor, track: bool| {
        let _g = (!track).then(relmobnet::autograd::no_grad);
        let f = model.features.forward(x, Mode::Eval).unwrap();
        pool::adaptive_avg_pool2d(&f, 1, 1).unwrap().reshape([1, 960]).unwrap()
    };
    let head_loss = |f1: &Tensor, f2: &Tensor| {
        let feat = layout::concat(&[f1, f2]).unwrap();
        let th = model
            .t_head
            .fc2
            .forward(&relmobnet::ops::elementwise::relu(&model.t_head.fc1.forward(&feat).unwrap()).unwrap())
            .unwrap();
        let qh = model
            .q_head
            .fc2
            .forward(&relmobnet::ops::elementwise::relu(&model.q_head.fc1.forward(&feat).unwrap()).unwrap())
            .unwrap();
        loss::pose_loss(&th, &qh, &t, &q).unwrap()
    };
    let both = head_loss(&pooled(&x1, true), &pooled(&x2, true)).backward().unwrap();
    let only1 = head_loss(&pooled(&x1, true), &pooled(&x2, false)).backward().unwrap();
    let only2 = head_loss(&pooled(&x1, false), &pooled(&x2, true)).backward().unwrap();
    let full = f64s(&both.get(&weight).unwrap().to_vec().unwrap());
    let sum: Vec<f64> = only1
        .get(&weight)
        .unwrap()
        .to_vec()
        .unwrap()
        .iter()
        .zip(only2.get(&weight).unwrap().to_vec().unwrap())
        .map(|(a, b)| (*a + b) as f64)
        .collect();
    assert_close(
        "shared backbone weight gradient",
        &full.iter().map(|&v| v as f32).collect::<Vec<_>>(),
        &sum,
        1e-5,
        1e-5,
    );
    // And the full model's forward uses the same weights for both images.
    let out = model.forward(&x1, &x1, Mode::Eval).unwrap().features.to_vec().unwrap();
    assert_eq!(out[..960], out[960..], "identical images give identical halves of the features");
}

#[test]
fn texel_mirrors_change_no_value_of_a_training_step() {
    // The same model, inputs and loss on a device with texel mirrors (on a CPU adapter) and
    // on one with storage-buffer loads only: the texel kernels read the same values and sum
    // in the same order, so the loss and every gradient agree bit for bit. The batch-norm
    // statistics from the GEMM (`ops::matmul::stats`, texel kernels only, another summation order:
    // tested in matmul_stats.rs and by the PyTorch fixtures) are off on both. (Where the
    // adapter is a GPU both runs take the buffer path and agree trivially.)
    let cpu = gpu().adapter_info().is_some_and(|i| i.device_type == relmobnet::wgpu::DeviceType::Cpu);
    assert!(!cpu || gpu().texels(), "a CPU adapter reads through texel mirrors by default");
    let mut rng = rng("texel_mirror_step");
    let images = rng.uniform_vec(4 * 3 * 64 * 96, -1.0, 1.0); // the fixtures' size (kernels compiled once)
    let run = |texels: bool| {
        let dev = relmobnet::Gpu::new().unwrap();
        dev.set_texels(texels && gpu().texels()).unwrap();
        dev.set_gemm_statistics(false);
        let put = |v: &[f32], dims: &[usize]| Tensor::from_slice(&dev, v, dims.to_vec()).unwrap();
        let mut model = RelMobNet::new(&dev, 7).unwrap();
        let x = put(&images, &[4, 3, 64, 96]);
        let out = model.forward_stacked(&x, Mode::Train).unwrap();
        let t = put(&[0.3, -0.2, 0.9, 0.1, 0.5, -0.7], &[2, 3]);
        let q = put(&[0.9, 0.1, -0.3, 0.2, 0.5, 0.5, 0.5, 0.5], &[2, 4]);
        let l = loss::pose_loss(&out.translation, &out.rotation, &t, &q).unwrap();
        let grads = l.backward().unwrap();
        let mut values = vec![l.item().unwrap()];
        for (_, p) in model.parameters() {
            values.extend(grads.get(&p).unwrap().to_vec().unwrap());
        }
        values
    };
    let (texels, buffers) = (run(true), run(false));
    assert_eq!(texels.len(), buffers.len());
    let differ = texels.iter().zip(&buffers).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
    assert_eq!(differ, 0, "{differ} of {} values differ (loss {} vs {})", texels.len(), texels[0], buffers[0]);
}

#[test]
fn inference_adds_the_projection_into_the_skip_connection_in_place() {
    // An inverted-residual block at inference, with x held by no one else, returns x's own
    // elements with the projection added (conv::pointwise_kmajor_add_into), bit for bit the separate add;
    // with a clone of x held it leaves x alone. Blocks 11 (squeeze-excite, 17 × 30: small
    // planes) and 3 (the batched vec4 GEMM at 34 × 60) of MobileNetV3-Large, random weights and
    // running statistics so the folded batch norm is not the identity.
    use relmobnet::nn::{InvertedResidual, MOBILENET_V3_LARGE};
    let mut rng = rng("residual_in_place");
    for (block, h, w) in [(11, 17, 30), (2, 34, 60)] {
        let config = MOBILENET_V3_LARGE[block];
        let mut b = InvertedResidual::new(gpu(), &mut rng, config).unwrap();
        assert!(b.has_residual());
        let mut fill = |_name: String, slot: Slot| match slot {
            Slot::Param(t) | Slot::Buffer(t) => {
                let v = rng.uniform_vec(t.numel(), 0.5, 1.5);
                *t = upload(&v, t.dims());
            }
            Slot::Counter(_) => {}
        };
        b.visit("", &mut fill);
        let _g = relmobnet::autograd::no_grad();
        let xv = rng.uniform_vec(2 * config.input * h * w, -1.0, 1.0);
        let want = b.forward(&upload(&xv, &[2, config.input, h, w]), Mode::Eval).unwrap().to_vec().unwrap();
        let x = upload(&xv, &[2, config.input, h, w]);
        let id = x.id();
        let y = b.forward_owned(x, Mode::Eval).unwrap();
        assert_eq!(y.id(), id, "block {block}: the sum went to a new tensor");
        assert_eq!(y.to_vec().unwrap(), want, "block {block}: in place differs from conv then add");
        let x = upload(&xv, &[2, config.input, h, w]);
        let held = x.clone();
        let y = b.forward_owned(x, Mode::Eval).unwrap();
        assert_ne!(y.id(), held.id(), "block {block}: wrote into a shared input");
        assert_eq!(held.to_vec().unwrap(), xv, "block {block}: the held input changed");
        assert_eq!(y.to_vec().unwrap(), want);
    }
}

/// Inference of the late stages channel-major ([C, N, H, W], `nn::channel_major`) computes
/// the NCHW path's features bit for bit: the fixture model (random weights and running
/// statistics, so every folded batch norm is far from the identity) at the main job's 96×170
/// (blocks 6–14 channel-major: 6×11 and 3×6 planes) with 4 images (N·H·W a multiple of 4:
/// the vec4 GEMM) and 3 (the scalar-column path), at 97×65 (from the 2×4… planes on), and at
/// 35×33, channel-major from block 0 (17×18) on (a block without expansion, every SE block).
/// That the path ran is counted: one repeated depthwise fold per channel-major block.
#[test]
fn channel_major_late_stages_give_the_nchw_features_bit_for_bit() {
    use relmobnet::nn::{backbone_shapes, fold_counts, LateStages};
    let model = fixture_model();
    let mut rng = rng("channel_major");
    let _g = relmobnet::autograd::no_grad();
    for (n, h, w) in [(4usize, 96usize, 170usize), (3, 96, 170), (2, 65, 97), (2, 33, 35)] {
        let x = upload(&rng.uniform_vec(n * 3 * h * w, -2.0, 2.0), &[n, 3, h, w]);
        let made = || fold_counts().1;
        let before = made();
        let nchw = model.features.forward_with(&x, Mode::Eval, LateStages::Nchw).unwrap().to_vec().unwrap();
        let nchw_folds = made() - before;
        let before = made();
        let auto = model.features.forward_with(&x, Mode::Eval, LateStages::Auto).unwrap().to_vec().unwrap();
        let late_blocks = backbone_shapes(h, w).blocks.iter().skip_while(|b| (b.oh * b.ow) % 4 == 0).count();
        assert!(late_blocks > 0, "{h}×{w} has no late stage to test");
        assert_eq!(made() - before, nchw_folds + late_blocks as u64, "{n}×{h}×{w}: the channel-major path did not run");
        assert_eq!(auto.len(), nchw.len());
        let differ = auto.iter().zip(&nchw).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "{n}×{h}×{w}: {differ} of {} features differ", auto.len());
    }
}
