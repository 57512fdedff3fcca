//! Embedding in a host wgpu application: frames from host textures give the input (and the
//! pose) the PNG path gives, the engine's commands run in the host's submission order, the
//! non-blocking readback completes when the host polls, and the engine runs within WebGPU's
//! default limits and no optional features (a portable device).

use relmobnet::data::images;
use relmobnet::nn::{Mode, RelMobNet};
use relmobnet::ops::frame::frame_to_input;
use relmobnet::{Gpu, GpuOptions, Tensor};

use crate::common::*;

fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

fn f32_to_f16_bits(v: f32) -> u16 {
    // Round-to-nearest for the normal range used here ([0, 1]); zero for tiny values.
    if v < 6.2e-5 {
        return 0;
    }
    let bits = v.to_bits();
    let exp = ((bits >> 23) & 0xff) as i32 - 127 + 15;
    let mant = bits & 0x7f_ffff;
    (((exp as u32) << 10 | (mant >> 13)) + ((mant >> 12) & 1)) as u16
}

/// A texture of `format` holding the RGB8 image (alpha 255), as a host would render it.
fn texture_from_rgb(gpu: &Gpu, rgb: &image::RgbImage, format: wgpu::TextureFormat) -> wgpu::Texture {
    let (w, h) = rgb.dimensions();
    let tex = gpu.device().create_texture(&wgpu::TextureDescriptor {
        label: Some("host frame"),
        size: wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    let (bytes, bpp): (Vec<u8>, u32) = match format {
        wgpu::TextureFormat::Rgba16Float => {
            let mut b = Vec::new();
            for p in rgb.pixels() {
                for c in [p[0], p[1], p[2]] {
                    b.extend(f32_to_f16_bits(srgb_to_linear(c as f32 / 255.0)).to_le_bytes());
                }
                b.extend(f32_to_f16_bits(1.0).to_le_bytes());
            }
            (b, 8)
        }
        _ => (rgb.pixels().flat_map(|p| [p[0], p[1], p[2], 255]).collect(), 4),
    };
    gpu.queue().write_texture(
        wgpu::TexelCopyTextureInfo {
            texture: &tex,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        &bytes,
        wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(w * bpp), rows_per_image: Some(h) },
        wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
    );
    tex
}

fn synth_frame(seed: u64, w: usize, h: usize) -> image::RgbImage {
    let pose =
        relmobnet::data::synth::walk(&relmobnet::data::synth::World::square(), &mut relmobnet::rng::Rng::new(seed), 1)
            [0];
    image::RgbImage::from_raw(w as u32, h as u32, relmobnet::data::synth::render(&pose, w, h, 1)).unwrap()
}

#[test]
fn host_textures_give_the_png_path_input_and_pose() {
    let dir = std::env::temp_dir().join(format!("relmobnet-embed-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (a, b) = (synth_frame(1, 192, 108), synth_frame(2, 192, 108));
    a.save(dir.join("a.png")).unwrap();
    b.save(dir.join("b.png")).unwrap();
    let height = 54;
    let cpu_a = images::load(&dir.join("a.png"), height).unwrap();
    // Tolerances (normalised units, std ≈ 0.225): RGBA8 is the same arithmetic in another
    // order (1e-4); RGBA8-sRGB recovers the stored bytes exactly by rounding (1e-4); RGBA16F
    // stores linear light with a 2⁻¹¹ relative step and the adapter's pow is approximate
    // (lavapipe: ≈ 1.3e-3 in [0, 1] seen), so 1e-2 (≈ 0.6/255).
    for (format, tol) in [
        (wgpu::TextureFormat::Rgba8Unorm, 1e-4),
        (wgpu::TextureFormat::Rgba8UnormSrgb, 1e-4),
        (wgpu::TextureFormat::Rgba16Float, 1e-2),
    ] {
        let t = frame_to_input(gpu(), &texture_from_rgb(gpu(), &a, format), height).unwrap();
        assert_eq!(t.dims(), &[1, 3, cpu_a.height, cpu_a.width]);
        assert_close(&format!("{format:?} frame"), &t.to_vec().unwrap(), &f64s(&cpu_a.data), 1.0, tol);
    }
    let model = RelMobNet::new(gpu(), 4).unwrap();
    let from_files =
        relmobnet::inference::predict_files(gpu(), &model, &dir.join("a.png"), &dir.join("b.png"), height).unwrap();
    let ta = frame_to_input(gpu(), &texture_from_rgb(gpu(), &a, wgpu::TextureFormat::Rgba8UnormSrgb), height).unwrap();
    let tb = frame_to_input(gpu(), &texture_from_rgb(gpu(), &b, wgpu::TextureFormat::Rgba8UnormSrgb), height).unwrap();
    let from_textures = model.predict(&ta, &tb).unwrap();
    // The inputs agree to summation order; through the network the pose moves by ≲ 1e-3.
    for (x, y) in from_files.translation.iter().zip(&from_textures.translation) {
        assert!((x - y).abs() < 1e-3 * (1.0 + x.abs()), "translation {from_files:?} vs {from_textures:?}");
    }
    assert!(relmobnet::pose::rotation_error_deg(from_files.rotation, from_textures.rotation) < 0.1);
    // Unsupported formats and usages are clear errors.
    let bad = gpu().device().create_texture(&wgpu::TextureDescriptor {
        label: None,
        size: wgpu::Extent3d { width: 64, height: 64, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::R8Unorm,
        usage: wgpu::TextureUsages::TEXTURE_BINDING,
        view_formats: &[],
    });
    assert!(frame_to_input(gpu(), &bad, 48).unwrap_err().to_string().contains("R8Unorm"));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn engine_commands_run_in_the_host_submission_order() {
    let g = Gpu::with_options(&GpuOptions::default()).unwrap();
    let device = g.device();
    let host = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("host"),
        size: 64 * 4,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    for engine_first in [true, false] {
        g.queue().write_buffer(&host, 0, bytemuck::cast_slice(&[7.0f32; 64]));
        let t = Tensor::zeros(&g, [64]).unwrap();
        g.synchronize().unwrap();
        relmobnet::ops::elementwise::fill(&t, 2.0).unwrap();
        let engine = g.take_commands().expect("recorded work");
        let mut enc = device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(t.buffer().0, 0, &host, 0, 64 * 4);
        let host_cb = enc.finish();
        if engine_first {
            g.queue().submit([engine, host_cb]);
        } else {
            g.queue().submit([host_cb, engine]);
        }
        g.host_submitted();
        let seen = Tensor::from_buffer(&g, host.clone(), 0, [64]).unwrap().to_vec().unwrap();
        let want = if engine_first { 2.0 } else { 0.0 };
        assert!(seen.iter().all(|&v| v == want), "engine first = {engine_first}: host saw {}", seen[0]);
    }
}

#[test]
fn non_blocking_readback_completes_when_the_host_polls() {
    let model = RelMobNet::new(gpu(), 2).unwrap();
    let mut rng = rng("async_readback");
    let x1 = upload(&rng.uniform_vec(3 * 96 * 170, -1.0, 1.0), &[1, 3, 96, 170]);
    let x2 = upload(&rng.uniform_vec(3 * 96 * 170, -1.0, 1.0), &[1, 3, 96, 170]);
    // Long work queued ahead of the pose: a forward pass over 8 pairs at the pose's own size
    // (the pipelines it compiles are the prediction's), read back without waiting. The pose's
    // readback lands behind it in the queue, and a mapping completes only when the device is
    // polled: right after `predict_async` returns, with no poll in between, the pose cannot
    // be there. (Were `predict_async` to wait for the GPU, it would be.)
    let big = upload(&rng.uniform_vec(16 * 3 * 96 * 170, -1.0, 1.0), &[16, 3, 96, 170]);
    let ahead = model.forward_stacked(&big, Mode::Eval).unwrap().rotation.read_async().unwrap();
    let mut pending = model.predict_async(&x1, &x2).unwrap();
    assert!(pending.try_take().is_none(), "the pose was there before any poll: predict_async blocked");
    let start = std::time::Instant::now();
    let pose = loop {
        let _ = gpu().device().poll(wgpu::PollType::Poll);
        if let Some(p) = pending.try_take() {
            break p.unwrap();
        }
        assert!(start.elapsed().as_secs() < 120, "the readback never completed");
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    assert!(ahead.is_ready(), "the work queued ahead of the pose finished first");
    drop(ahead);
    assert_eq!(pose, model.predict(&x1, &x2).unwrap(), "the same pose as the blocking path");
    // Both one-pair entry points refuse a batch instead of answering for its first pair.
    let two = upload(&rng.uniform_vec(2 * 3 * 96 * 170, -1.0, 1.0), &[2, 3, 96, 170]);
    for e in [model.predict_async(&two, &two).err().unwrap(), model.predict(&two, &two).unwrap_err()] {
        assert!(e.to_string().contains("one pair"), "{e}");
    }
}

#[test]
fn kernels_run_within_webgpu_default_limits() {
    // A portable device: wgpu::Limits::default() and no optional features, as a browser or
    // a modest GPU offers. The same kernels must run and give the same results.
    let portable = Gpu::with_options(&GpuOptions { portable_limits: true, ..Default::default() }).unwrap();
    assert!(portable.features().is_empty());
    assert_eq!(
        portable.limits().max_storage_buffer_binding_size,
        wgpu::Limits::default().max_storage_buffer_binding_size
    );
    let mut rng = rng("portable");
    let data = rng.uniform_vec(2 * 3 * 64 * 96, -1.0, 1.0); // the model tests' size: kernels compiled once a run
    let run = |g: &Gpu| {
        let model = RelMobNet::new(g, 9).unwrap();
        let x = Tensor::from_slice(g, &data, [2, 3, 64, 96]).unwrap().requires_grad_leaf();
        let out = model.forward_stacked(&x, Mode::Train).unwrap();
        let t = Tensor::from_slice(g, &[0.1; 3], [1, 3]).unwrap();
        let q = Tensor::from_slice(g, &[1.0, 0.0, 0.0, 0.0], [1, 4]).unwrap();
        let l = relmobnet::ops::loss::pose_loss(&out.translation, &out.rotation, &t, &q).unwrap();
        let grads = l.backward().unwrap();
        (l.item().unwrap(), grads.get(&x).unwrap().to_vec().unwrap())
    };
    let (l1, g1) = run(gpu());
    let (l2, g2) = run(&portable);
    assert_eq!(l1, l2, "the same kernels on the same adapter give the same loss");
    assert_eq!(g1, g2, "and the same input gradient");
}
