//! The runtime: adapter choice, a host-provided device, the pool's allocation counter, the
//! pipeline cache, autograd semantics (sharing, accumulation, inference mode) and errors.

use relmobnet::autograd::Grads;
use relmobnet::gpu::Binding;
use relmobnet::ops::matmul::linear;
use relmobnet::ops::{elementwise, loss, reduce};
use relmobnet::optim::{Adam, AdamConfig};
use relmobnet::rng::Rng;
use relmobnet::{Gpu, GpuOptions, Tensor};

use crate::common::*;

/// A device built by the test itself, as a host application would.
fn host_device() -> (wgpu::Device, wgpu::Queue) {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .unwrap_or_else(|e| panic!("no adapter: {e}\n{}", relmobnet::gpu::INSTALL_HINT));
    pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("host"),
        required_limits: adapter.limits(),
        ..Default::default()
    }))
    .unwrap()
}

struct Mlp {
    w1: Tensor,
    b1: Tensor,
    w2: Tensor,
    b2: Tensor,
}

impl Mlp {
    fn new(gpu: &Gpu, rng: &mut Rng, fin: usize, hidden: usize) -> Mlp {
        let leaf = |v: Vec<f32>, s: &[usize]| Tensor::from_slice(gpu, &v, s.to_vec()).unwrap().requires_grad_leaf();
        Mlp {
            w1: leaf(rng.uniform_vec(hidden * fin, -0.3, 0.3), &[hidden, fin]),
            b1: leaf(rng.uniform_vec(hidden, -0.1, 0.1), &[hidden]),
            w2: leaf(rng.uniform_vec(7 * hidden, -0.3, 0.3), &[7, hidden]),
            b2: leaf(rng.uniform_vec(7, -0.1, 0.1), &[7]),
        }
    }
    fn params(&self) -> [&Tensor; 4] {
        [&self.w1, &self.b1, &self.w2, &self.b2]
    }
    /// A pose-like loss on a split 7-wide output.
    fn loss(&self, x: &Tensor, t: &Tensor, q: &Tensor) -> Tensor {
        let h = elementwise::relu(&linear::linear(x, &self.w1, Some(&self.b1)).unwrap()).unwrap();
        let y = linear::linear(&h, &self.w2, Some(&self.b2)).unwrap();
        // Split [B, 7] into t [B, 3] and q [B, 4] by two more linear maps with fixed selectors.
        let batch = x.dims()[0];
        let sel_t: Vec<f32> = (0..3 * 7).map(|i| if i / 7 == i % 7 { 1.0 } else { 0.0 }).collect();
        let sel_q: Vec<f32> = (0..4 * 7).map(|i| if i % 7 == i / 7 + 3 { 1.0 } else { 0.0 }).collect();
        let gpu = x.gpu();
        let th = linear::linear(&y, &Tensor::from_slice(gpu, &sel_t, [3, 7]).unwrap(), None).unwrap();
        let qh = linear::linear(&y, &Tensor::from_slice(gpu, &sel_q, [4, 7]).unwrap(), None).unwrap();
        assert_eq!(th.dims(), &[batch, 3]);
        loss::pose_loss(&th, &qh, t, q).unwrap()
    }
}

#[test]
fn repeated_training_step_allocates_nothing_after_the_first() {
    let (device, queue) = host_device();
    let gpu = Gpu::from_device(device, queue);
    let mut rng = Rng::new(7);
    let mlp = Mlp::new(&gpu, &mut rng, 37, 65);
    let mut adam = Adam::new(AdamConfig::default()).unwrap();
    let batch = 19;
    let x = rng.uniform_vec(batch * 37, -1.0, 1.0);
    let t = rng.uniform_vec(batch * 3, -1.0, 1.0);
    let q = rng.uniform_vec(batch * 4, -1.0, 1.0);
    let mut after_first = None;
    let mut compiled_after_first = 0;
    let mut bind_groups = Vec::new();
    for step in 0..5 {
        let before = gpu.recorder_stats().bind_groups_created;
        let xt = Tensor::from_slice(&gpu, &x, [batch, 37]).unwrap();
        let tt = Tensor::from_slice(&gpu, &t, [batch, 3]).unwrap();
        let qt = Tensor::from_slice(&gpu, &q, [batch, 4]).unwrap();
        let loss = mlp.loss(&xt, &tt, &qt);
        let grads = loss.backward().unwrap();
        adam.step(&mlp.params(), &grads).unwrap();
        let value = loss.item().unwrap();
        assert!(value.is_finite());
        drop((grads, loss, xt, tt, qt));
        bind_groups.push(gpu.recorder_stats().bind_groups_created - before);
        if step == 0 {
            after_first = Some(gpu.pool_stats());
            compiled_after_first = gpu.pipelines_compiled();
        }
    }
    let first = after_first.unwrap();
    let last = gpu.pool_stats();
    eprintln!("pool after step 1: {first:?}\npool after step 5: {last:?}\nbind groups per step: {bind_groups:?}");
    assert_eq!(last.storage_allocations, first.storage_allocations, "storage buffers created after the first step");
    assert_eq!(last.uniform_allocations, first.uniform_allocations, "uniform buffers created after the first step");
    assert_eq!(last.readback_allocations, first.readback_allocations, "staging buffers created after the first step");
    assert_eq!(gpu.pipelines_compiled(), compiled_after_first, "each pipeline is built once");
    assert!(
        bind_groups.windows(2).skip(1).all(|w| w[0] == w[1]),
        "bind groups per step should be constant: {bind_groups:?}"
    );
}

#[test]
fn host_device_runs_kernels() {
    let (device, queue) = host_device();
    let gpu = Gpu::from_device(device, queue);
    let x = Tensor::from_slice(&gpu, &[-1.0, 0.5, 4.0], [3]).unwrap();
    assert_eq!(elementwise::relu(&x).unwrap().to_vec().unwrap(), vec![0.0, 0.5, 4.0]);
    assert_eq!(gpu.describe(), "host-provided device");
}

#[test]
fn adapter_by_name() {
    let name = gpu().adapter_info().unwrap().name.clone();
    let again = Gpu::with_options(&GpuOptions { adapter_name: Some(name.clone()), ..Default::default() }).unwrap();
    assert_eq!(again.adapter_info().unwrap().name, name);
    let e = Gpu::with_options(&GpuOptions { adapter_name: Some("no-such-adapter-xyz".into()), ..Default::default() })
        .unwrap_err()
        .to_string();
    assert!(e.contains("no-such-adapter-xyz") && e.contains(&name), "{e}");
}

#[test]
fn own_device_requests_the_adapter_limits() {
    let gpu = gpu();
    // lavapipe and real GPUs offer more than WebGPU's default 128 MiB binding size or 256 MiB buffers.
    let defaults = wgpu::Limits::default();
    assert!(gpu.limits().max_buffer_size >= defaults.max_buffer_size);
    assert!(gpu.limits().max_storage_buffer_binding_size >= defaults.max_storage_buffer_binding_size);
}

#[test]
fn a_tensor_used_twice_accumulates_both_gradients() {
    let mut rng = rng("used_twice");
    let x = rng.uniform_vec(12, -1.0, 1.0);
    let w = rng.uniform_vec(5 * 4, -1.0, 1.0);
    let xt = upload(&x, &[3, 4]);
    let wt = upload(&w, &[5, 4]).requires_grad_leaf();
    // The same weight reads two inputs (the siamese branches): dW = Σ over both.
    let x2 = elementwise::scale(&xt, 2.0).unwrap();
    let y1 = linear::linear(&xt, &wt, None).unwrap();
    let y2 = linear::linear(&x2, &wt, None).unwrap();
    let loss = reduce::sum(&elementwise::add(&y1, &y2).unwrap()).unwrap();
    let grads = loss.backward().unwrap();
    // dW[o, i] = Σ_b 3 x[b, i]
    let want: Vec<f64> = (0..20).map(|e| (0..3).map(|b| 3.0 * x[b * 4 + e % 4] as f64).sum()).collect();
    assert_close("shared weight gradient", &grads.get(&wt).unwrap().to_vec().unwrap(), &want, 1e-6, 1e-5);
    assert!(grads.get(&xt).is_none(), "an input that needs no gradient gets none");
}

#[test]
fn gradients_accumulate_over_micro_batches() {
    let mut rng = rng("micro_batches");
    let x = rng.uniform_vec(6 * 4, -1.0, 1.0);
    let w = rng.uniform_vec(3 * 4, -1.0, 1.0);
    let wt = upload(&w, &[3, 4]).requires_grad_leaf();
    let full = reduce::sum(&linear::linear(&upload(&x, &[6, 4]), &wt, None).unwrap()).unwrap().backward().unwrap();
    let mut acc = Grads::new();
    for half in x.chunks(12) {
        reduce::sum(&linear::linear(&upload(half, &[3, 4]), &wt, None).unwrap())
            .unwrap()
            .backward_into(&mut acc)
            .unwrap();
    }
    let want = f64s(&full.get(&wt).unwrap().to_vec().unwrap());
    assert_close("micro-batch sum", &acc.get(&wt).unwrap().to_vec().unwrap(), &want, 1e-6, 1e-6);
}

#[test]
fn inference_mode_records_nothing() {
    let wt = upload(&[1.0; 4], &[2, 2]).requires_grad_leaf();
    let x = upload(&[1.0; 2], &[1, 2]);
    let with_grad = linear::linear(&x, &wt, None).unwrap();
    assert!(with_grad.requires_grad());
    {
        let _guard = relmobnet::autograd::no_grad();
        let y = linear::linear(&x, &wt, None).unwrap();
        assert!(!y.requires_grad(), "no node under no_grad");
        assert!(reduce::sum(&y).unwrap().backward().is_err());
    }
    let plain = linear::linear(&x, &x.reshape([2, 1]).unwrap().reshape([1, 2]).unwrap(), None).unwrap();
    assert!(!plain.requires_grad(), "no node when no input requires gradients");
}

#[test]
fn backward_needs_a_scalar() {
    let x = upload(&[1.0, 2.0], &[2]).requires_grad_leaf();
    let y = elementwise::scale(&x, 2.0).unwrap();
    let e = y.backward().unwrap_err().to_string();
    assert!(e.contains("scalar") && e.contains("[2]"), "{e}");
}

#[test]
fn wrapping_host_buffers_is_checked() {
    let g = gpu();
    let device = g.device();
    let align = g.limits().min_storage_buffer_offset_alignment as u64;
    let storage = device.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: 4 * 64 + align,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let t = Tensor::from_buffer(g, storage.clone(), align, [64]).unwrap();
    elementwise::fill(&t, 2.0).unwrap();
    assert_eq!(t.to_vec().unwrap(), vec![2.0; 64]);
    let e = Tensor::from_buffer(g, storage.clone(), 4, [8]).unwrap_err().to_string();
    assert!(e.contains("min_storage_buffer_offset_alignment"), "{e}");
    let e = Tensor::from_buffer(g, storage, 0, [65 + align as usize]).unwrap_err().to_string();
    assert!(e.contains("needs") && e.contains("bytes"), "{e}");
    let uniform = device.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: 256,
        usage: wgpu::BufferUsages::UNIFORM,
        mapped_at_creation: false,
    });
    let e = Tensor::from_buffer(g, uniform, 0, [4]).unwrap_err().to_string();
    assert!(e.contains("STORAGE"), "{e}");
}

#[test]
fn wgpu_validation_errors_are_results() {
    let g = gpu();
    let t = upload(&[0.0; 4], &[4]);
    let (buffer, _) = t.buffer();
    // A binding past the end of its buffer is a wgpu validation error, caught by a scope.
    let bad = Binding { buffer, offset: 0, size: buffer.size() + 256 };
    let params = relmobnet::ops::elementwise::Params { n: 4, accumulate: 0, alpha: 0.0, _pad: 0 };
    let e = g
        .dispatch(
            &relmobnet::ops::elementwise::FILL,
            &[relmobnet::gpu::WG.set(64usize), relmobnet::ops::elementwise::ov::PER_THREAD.set(1usize)],
            &params,
            &[bad],
            (1, 1, 1),
        )
        .unwrap_err();
    assert!(matches!(e, relmobnet::Error::Wgpu { .. }), "{e}");
}

#[test]
fn bindings_beyond_the_device_limit_are_refused_with_the_limit_named() {
    let g = gpu();
    let limit = g.limits().max_storage_buffer_binding_size;
    let n = (limit / 4) as usize + 16;
    let e = Tensor::zeros(g, [n]).unwrap_err().to_string();
    assert!(
        (e.contains("max_storage_buffer_binding_size") || e.contains("max_buffer_size")) && e.contains(&g.describe()),
        "{e}"
    );
}

#[test]
fn a_destroyed_device_is_an_error_not_a_panic() {
    let g = Gpu::new().unwrap();
    let x = Tensor::from_slice(&g, &[1.0, -2.0, 3.0], [3]).unwrap();
    assert_eq!(elementwise::relu(&x).unwrap().to_vec().unwrap(), vec![1.0, 0.0, 3.0]);
    g.device().destroy();
    let r = elementwise::relu(&x).and_then(|y| y.to_vec());
    let e = r.expect_err("work on a destroyed device must fail");
    eprintln!("after Device::destroy: {e}");
    assert!(matches!(e, relmobnet::Error::DeviceLost(_)), "expected DeviceLost, got: {e}");
    assert!(e.to_string().contains(&g.describe()), "the error names the adapter: {e}");
}
