//! The engine inside a host wgpu application. The host creates its own device, renders two
//! views of a small textured room with its own render pipeline into two textures (a real,
//! headless render pass), and hands the textures to the engine, which turns them into the
//! model's input on the GPU and predicts the relative pose — the frames never leave the GPU.
//! It prints the prediction beside the ground truth of the two camera poses.
//!
//! `cargo run --release --example embed_wgpu [-- --weights CHECKPOINT]`; without --weights it
//! uses runs/synth-two-stage/checkpoints/stage2.safetensors when train_cambridge has written
//! it, else an untrained model (and says so).

use std::path::PathBuf;

use glam::{DMat4, DQuat, DVec3};
use relmobnet::nn::RelMobNet;
use relmobnet::pose::{self, CameraPose};
use relmobnet::{wgpu, Gpu};

const WIDTH: u32 = 480;
const HEIGHT: u32 = 270;

const SCENE_WGSL: &str = r#"
struct Camera { view_proj: mat4x4<f32> }
@group(0) @binding(0) var<uniform> camera: Camera;

struct VsOut { @builtin(position) clip: vec4<f32>, @location(0) world: vec3<f32>, @location(1) surface: f32 }

@vertex
fn vs(@location(0) pos: vec3<f32>, @location(1) surface: f32) -> VsOut {
    var o: VsOut;
    o.clip = camera.view_proj * vec4<f32>(pos, 1.0);
    o.world = pos;
    o.surface = surface;
    return o;
}

fn hash(p: vec2<f32>) -> f32 { return fract(sin(dot(p, vec2<f32>(127.1, 311.7))) * 43758.5453); }

@fragment
fn fs(i: VsOut) -> @location(0) vec4<f32> {
    // Each surface has its own colour and pattern (tiles, stripes, panels), so views differ.
    let s = u32(i.surface + 0.5);
    var uv = i.world.xz;
    if (s == 1u || s == 2u) { uv = i.world.zy; }
    if (s == 3u || s == 4u) { uv = i.world.xy; }
    let cell = floor(uv * vec2<f32>(1.0, 1.0));
    let h = hash(cell + vec2<f32>(f32(s) * 17.0, 3.0));
    let line = min(fract(uv.x), fract(uv.y)) < 0.06;
    var base = vec3<f32>(0.6, 0.55, 0.5);
    if (s == 1u) { base = vec3<f32>(0.75, 0.25, 0.2); }
    if (s == 2u) { base = vec3<f32>(0.2, 0.45, 0.75); }
    if (s == 3u) { base = vec3<f32>(0.85, 0.8, 0.3); }
    if (s == 4u) { base = vec3<f32>(0.3, 0.7, 0.4); }
    var c = base * (0.7 + 0.5 * h);
    if (line) { c = vec3<f32>(0.95); }
    // The render target is sRGB: write linear light.
    return vec4<f32>(pow(c, vec3<f32>(2.2)), 1.0);
}
"#;

/// Quads of a room (camera convention: x right, y down, z forward), with a surface id each.
fn room() -> Vec<[f32; 4]> {
    let quad = |a: [f32; 3], b: [f32; 3], c: [f32; 3], d: [f32; 3], s: f32| {
        [a, b, c, a, c, d].map(|p| [p[0], p[1], p[2], s]).to_vec()
    };
    let (x, top, floor, back, front) = (8.0, -6.0, 1.6, -12.0, 14.0);
    let mut v = Vec::new();
    v.extend(quad([-x, floor, back], [x, floor, back], [x, floor, front], [-x, floor, front], 0.0));
    v.extend(quad([-x, top, back], [-x, floor, back], [-x, floor, front], [-x, top, front], 1.0));
    v.extend(quad([x, top, front], [x, floor, front], [x, floor, back], [x, top, back], 2.0));
    v.extend(quad([-x, top, front], [-x, floor, front], [x, floor, front], [x, top, front], 3.0));
    v.extend(quad([x, top, back], [x, floor, back], [-x, floor, back], [-x, top, back], 4.0));
    v
}

/// Clip-space matrix for a camera pose (world-to-camera R, centre c) with the paper's
/// intrinsics (FOV 61.9°): pixel y grows downwards, as the camera's y axis.
fn view_proj(p: &CameraPose) -> [[f32; 4]; 4] {
    let r = glam::DMat3::from_quat(p.rotation);
    let view = DMat4::from_cols(
        r.x_axis.extend(0.0),
        r.y_axis.extend(0.0),
        r.z_axis.extend(0.0),
        (-(r * p.centre)).extend(1.0),
    );
    let f = WIDTH as f64 / (2.0 * (pose::CAMBRIDGE_FOV_DEG.to_radians() / 2.0).tan());
    let (near, far) = (0.1, 100.0);
    let proj = DMat4::from_cols(
        glam::DVec4::new(2.0 * f / WIDTH as f64, 0.0, 0.0, 0.0),
        glam::DVec4::new(0.0, -2.0 * f / HEIGHT as f64, 0.0, 0.0),
        glam::DVec4::new(0.0, 0.0, far / (far - near), 1.0),
        glam::DVec4::new(0.0, 0.0, -near * far / (far - near), 0.0),
    );
    (proj * view).as_mat4().to_cols_array_2d()
}

fn render(device: &wgpu::Device, queue: &wgpu::Queue, camera: &CameraPose) -> wgpu::Texture {
    use wgpu::util::DeviceExt;
    let target = device.create_texture(&wgpu::TextureDescriptor {
        label: Some("frame"),
        size: wgpu::Extent3d { width: WIDTH, height: HEIGHT, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba8UnormSrgb,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
        view_formats: &[],
    });
    let depth = device.create_texture(&wgpu::TextureDescriptor {
        label: Some("depth"),
        size: target.size(),
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Depth32Float,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
        view_formats: &[],
    });
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("room"),
        source: wgpu::ShaderSource::Wgsl(SCENE_WGSL.into()),
    });
    let vertices = room();
    let vbuf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("room"),
        contents: bytemuck::cast_slice(&vertices),
        usage: wgpu::BufferUsages::VERTEX,
    });
    let ubuf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("camera"),
        contents: bytemuck::cast_slice(&view_proj(camera)),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("room"),
        layout: None,
        vertex: wgpu::VertexState {
            module: &module,
            entry_point: Some("vs"),
            compilation_options: Default::default(),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: 16,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32],
            })],
        },
        fragment: Some(wgpu::FragmentState {
            module: &module,
            entry_point: Some("fs"),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::TextureFormat::Rgba8UnormSrgb.into())],
        }),
        primitive: wgpu::PrimitiveState::default(),
        depth_stencil: Some(wgpu::DepthStencilState {
            format: wgpu::TextureFormat::Depth32Float,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: Default::default(),
        multiview_mask: None,
        cache: None,
    });
    let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[wgpu::BindGroupEntry { binding: 0, resource: ubuf.as_entire_binding() }],
    });
    let mut enc = device.create_command_encoder(&Default::default());
    {
        let color = target.create_view(&Default::default());
        let depth_view = depth.create_view(&Default::default());
        let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("room"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &color,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r: 0.5, g: 0.7, b: 0.9, a: 1.0 }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &depth_view,
                depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Store }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind, &[]);
        pass.set_vertex_buffer(0, vbuf.slice(..));
        pass.draw(0..vertices.len() as u32, 0..1);
    }
    queue.submit([enc.finish()]);
    target
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let weights = args.iter().position(|a| a == "--weights").and_then(|i| args.get(i + 1)).map(PathBuf::from);

    // The host's own device; the engine borrows it.
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))?;
    let (device, queue) = pollster::block_on(
        adapter.request_device(&wgpu::DeviceDescriptor { required_limits: adapter.limits(), ..Default::default() }),
    )?;
    println!("host adapter: {}", adapter.get_info().name);

    let cam1 = CameraPose::new(DVec3::ZERO, DQuat::IDENTITY);
    let cam2 = CameraPose::new(DVec3::new(0.8, -0.1, 1.5), DQuat::from_rotation_y(-0.14));
    let (frame1, frame2) = (render(&device, &queue, &cam1), render(&device, &queue, &cam2));

    let gpu = Gpu::from_device(device.clone(), queue.clone());
    let default_ckpt = PathBuf::from("runs/synth-two-stage/checkpoints/stage2.safetensors");
    let (model, height) = match weights.or_else(|| default_ckpt.is_file().then_some(default_ckpt)) {
        Some(path) => {
            let (m, info) = relmobnet::inference::load_model(&gpu, &path)?;
            println!("weights: {}", path.display());
            (m, info.input_height.unwrap_or(96))
        }
        None => {
            println!("weights: none found (run `cargo run --release --example train_cambridge` first, or pass --weights): the model is untrained");
            (RelMobNet::new(&gpu, 0)?, 96)
        }
    };
    let x1 = relmobnet::ops::frame::frame_to_input(&gpu, &frame1, height)?;
    let x2 = relmobnet::ops::frame::frame_to_input(&gpu, &frame2, height)?;
    // Non-blocking: the host keeps polling its device (a render loop would draw meanwhile).
    let mut pending = model.predict_async(&x1, &x2)?;
    let mut polls = 0;
    let predicted = loop {
        device.poll(wgpu::PollType::Poll)?;
        if let Some(p) = pending.try_take() {
            break p?;
        }
        polls += 1;
        std::thread::sleep(std::time::Duration::from_millis(2));
    };
    let truth = pose::relative(&cam1, &cam2);
    let q = pose::wxyz(truth.rotation);
    println!(
        "ground truth: t = [{:.3}, {:.3}, {:.3}]  q = [{:.4}, {:.4}, {:.4}, {:.4}]",
        truth.translation.x, truth.translation.y, truth.translation.z, q[0], q[1], q[2], q[3]
    );
    let (t, r) = (predicted.translation, predicted.rotation);
    println!(
        "predicted:    t = [{:.3}, {:.3}, {:.3}]  q = [{:.4}, {:.4}, {:.4}, {:.4}]  (after {polls} host polls)",
        t[0], t[1], t[2], r[0], r[1], r[2], r[3]
    );
    println!(
        "errors: translation {:.3} m, rotation {:.2}°",
        pose::translation_error(t, truth.translation.to_array()),
        pose::rotation_error_deg(r, q)
    );
    Ok(())
}
