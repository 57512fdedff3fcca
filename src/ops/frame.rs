//! Host frames (textures) → normalised model input on the GPU, matching the PNG path.

use crate::error::{Error, Result};
use crate::gpu::{Access, Bound, Gpu, KernelSpec, ShaderFamily};
use crate::ops::RW;
use crate::preprocess::{resized_width, MIN_SIDE};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily =
    crate::shader_family!("frame_input", include_str!("../../shaders/frame_input.wgsl"), Params, [ov::WG]);

/// The family's override constants.
pub mod ov {
    pub use crate::gpu::WG;
}

crate::kernel_params! {
    /// Mirrors `Params` in frame_input.wgsl.
    pub struct Params {
        pub src_w: u32,
        pub src_h: u32,
        pub out_w: u32,
        pub out_h: u32,
        pub encode_srgb: u32,
        pub quantize8: u32,
        pub scale_x: f32,
        pub scale_y: f32,
    }
}

pub const CONVERT: KernelSpec = KernelSpec::new(&FAMILY, "convert", &[Access::Texture, RW]);

const WG: usize = 64;

/// Converts a host texture (RGBA8, RGBA8-sRGB or RGBA16F, 2-D, TEXTURE_BINDING usage) into a
/// [1, 3, height, width'] input tensor, width' keeping the aspect ratio.
pub fn frame_to_input(gpu: &Gpu, texture: &wgpu::Texture, height: usize) -> Result<Tensor> {
    let encode_srgb = match texture.format() {
        wgpu::TextureFormat::Rgba8Unorm => 0,
        wgpu::TextureFormat::Rgba8UnormSrgb | wgpu::TextureFormat::Rgba16Float => 1,
        other => {
            return Err(Error::InvalidArgument(format!(
                "frame_to_input: texture format {other:?}; expected Rgba8Unorm, Rgba8UnormSrgb or Rgba16Float"
            )))
        }
    };
    if !texture.usage().contains(wgpu::TextureUsages::TEXTURE_BINDING) {
        return Err(Error::InvalidArgument(format!(
            "frame_to_input: the texture has usage {:?}, which lacks TEXTURE_BINDING",
            texture.usage()
        )));
    }
    let (w, h) = (texture.width() as usize, texture.height() as usize);
    if w < MIN_SIDE || h < MIN_SIDE || height < MIN_SIDE {
        return Err(Error::InvalidArgument(format!(
            "frame_to_input: a {w}×{h} frame at height {height}; both need at least {MIN_SIDE} px"
        )));
    }
    let out_w = resized_width(w, h, height);
    let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
    let out = Tensor::uninit(gpu, [1, 3, height, out_w])?;
    let params = Params {
        src_w: w as u32,
        src_h: h as u32,
        out_w: out_w as u32,
        out_h: height as u32,
        encode_srgb,
        quantize8: (texture.format() == wgpu::TextureFormat::Rgba8UnormSrgb) as u32,
        scale_x: (w as f64 / out_w as f64) as f32,
        scale_y: (h as f64 / height as f64) as f32,
    };
    gpu.dispatch_bound(
        &CONVERT,
        &[ov::WG.set(WG)],
        &params,
        &[Bound::Texture(&view), Bound::Buffer(out.binding())],
        (out_w.div_ceil(WG) as u32, height as u32, 1),
    )?;
    Ok(out)
}
