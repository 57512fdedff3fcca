//! Reflection padding (torch.nn.ReflectionPad2d) and nearest-neighbour upsampling by an
//! integer factor (F.interpolate(mode="nearest", scale_factor=s)): the style network's
//! padding and its upsampling variant (inference only); and im2col, the patches that let a
//! dense convolution run as a GEMM.

use crate::error::{Error, Result};
use crate::gpu::{grid, KernelSpec, ShaderFamily};
use crate::ops::{groups_for, R, RW};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "resample",
    concat!(include_str!("../../shaders/resample.wgsl"), include_str!("../../shaders/lib/index.wgsl")),
    Params,
    [ov::WG]
);

/// The family's override constants.
pub mod ov {
    pub use crate::gpu::WG;
}

crate::kernel_params! {
    /// Mirrors `Params` in resample.wgsl.
    pub struct Params {
        pub planes: u32,
        pub h: u32,
        pub w: u32,
        pub oh: u32,
        pub ow: u32,
        pub pad: u32,
        pub scale: u32,
        pub k: u32,
        pub stride: u32,
        pub _pad: [u32; 3],
    }
}

pub const REFLECTION_PAD: KernelSpec = KernelSpec::new(&FAMILY, "reflection_pad", &[R, RW]);
pub const UPSAMPLE_NEAREST: KernelSpec = KernelSpec::new(&FAMILY, "upsample_nearest", &[R, RW]);
pub const IM2COL: KernelSpec = KernelSpec::new(&FAMILY, "im2col", &[R, RW]);
pub const IM2COL_TRANSPOSED: KernelSpec = KernelSpec::new(&FAMILY, "im2col_transposed", &[R, RW]);

const WG: usize = 64;

fn nchw(op: &'static str, x: &Tensor) -> Result<[usize; 4]> {
    match x.dims() {
        [n, c, h, w] => Ok([*n, *c, *h, *w]),
        _ => Err(Error::shape(op, format!("input must be [N, C, H, W], got {}", x.shape()))),
    }
}

/// A launch's settings beyond the sizes; `k` > 0 makes it a patch matrix (C·k² channels out).
#[derive(Default)]
struct Settings {
    pad: usize,
    scale: usize,
    k: usize,
    stride: usize,
}

fn launch(
    spec: &KernelSpec,
    x: &Tensor,
    [n, c, h, w]: [usize; 4],
    (oh, ow): (usize, usize),
    s: Settings,
) -> Result<Tensor> {
    let y = Tensor::uninit(x.gpu(), [n, c * s.k.max(1).pow(2), oh, ow])?;
    let params = Params {
        planes: (n * c) as u32,
        h: h as u32,
        w: w as u32,
        oh: oh as u32,
        ow: ow as u32,
        pad: s.pad as u32,
        scale: s.scale as u32,
        k: s.k as u32,
        stride: s.stride as u32,
        _pad: [0; 3],
    };
    x.gpu().dispatch(spec, &[ov::WG.set(WG)], &params, &[x.binding(), y.binding()], grid(groups_for(y.numel(), WG)))?;
    Ok(y)
}

/// [N, C, H, W] → [N, C, H + 2·pad, W + 2·pad], the border mirrored; pad < H and pad < W.
pub fn reflection_pad2d(x: &Tensor, pad: usize) -> Result<Tensor> {
    crate::ops::inference_only("reflection_pad2d", &[x])?;
    let dims @ [_, _, h, w] = nchw("reflection_pad2d", x)?;
    if pad >= h || pad >= w {
        return Err(Error::shape(
            "reflection_pad2d",
            format!("padding {pad} must be below the input's height and width (input {})", x.shape()),
        ));
    }
    launch(&REFLECTION_PAD, x, dims, (h + 2 * pad, w + 2 * pad), Settings { pad, ..Default::default() })
}

/// [N, C, H, W] → [N, C, s·H, s·W], each value repeated in an s × s block; s ≥ 1.
pub fn upsample_nearest2d(x: &Tensor, scale: usize) -> Result<Tensor> {
    crate::ops::inference_only("upsample_nearest2d", &[x])?;
    let dims @ [_, _, h, w] = nchw("upsample_nearest2d", x)?;
    if scale == 0 {
        return Err(Error::InvalidArgument("upsample_nearest2d: the scale factor must be at least 1".into()));
    }
    launch(&UPSAMPLE_NEAREST, x, dims, (h * scale, w * scale), Settings { scale, ..Default::default() })
}

/// The patch matrices' budget: im2col multiplies its input by k² (81 for a 9×9 kernel).
const PATCHES_MAX_BYTES: u64 = 256 << 20;

/// Whether a patch matrix of `floats` values fits the budget and the device's binding limit
/// (the GEMM paths that take patches fall back to direct kernels when it does not).
pub fn patches_fit(gpu: &crate::gpu::Gpu, floats: usize) -> bool {
    (floats as u64 * 4) <= PATCHES_MAX_BYTES.min(gpu.limits().max_storage_buffer_binding_size)
}

/// The patches of convolution `s` (zero padding, any stride) as [N, Cin·k², OH, OW]: the
/// right-hand side of the convolution as one GEMM per image.
pub fn im2col(x: &Tensor, s: &crate::ops::conv::shape::ConvShape) -> Result<Tensor> {
    launch(&IM2COL, x, [s.n, s.cin, s.h, s.w], (s.oh, s.ow), patch_settings(s))
}

/// The patches of the transposed convolution whose gather is `s`'s input gradient (`s.cout`
/// channels at `s.oh` × `s.ow` in, `s.h` × `s.w` out) as [N, Cout·k², H, W].
pub fn im2col_transposed(x: &Tensor, s: &crate::ops::conv::shape::ConvShape) -> Result<Tensor> {
    launch(&IM2COL_TRANSPOSED, x, [s.n, s.cout, s.oh, s.ow], (s.h, s.w), patch_settings(s))
}

fn patch_settings(s: &crate::ops::conv::shape::ConvShape) -> Settings {
    Settings { pad: s.cfg.padding, scale: 0, k: s.k, stride: s.cfg.stride }
}

pub mod reference {
    /// ReflectionPad2d on [planes, h, w] in f64, by PyTorch's rule written out per index.
    pub fn reflection_pad2d(x: &[f64], planes: usize, h: usize, w: usize, pad: usize) -> Vec<f64> {
        let mirror = |i: isize, n: usize| -> usize {
            let n = n as isize;
            (if i < 0 {
                -i
            } else if i >= n {
                2 * (n - 1) - i
            } else {
                i
            }) as usize
        };
        let (oh, ow) = (h + 2 * pad, w + 2 * pad);
        let mut y = Vec::with_capacity(planes * oh * ow);
        for p in 0..planes {
            for oy in 0..oh {
                for ox in 0..ow {
                    let iy = mirror(oy as isize - pad as isize, h);
                    let ix = mirror(ox as isize - pad as isize, w);
                    y.push(x[(p * h + iy) * w + ix]);
                }
            }
        }
        y
    }

    /// Nearest upsampling by `scale` on [planes, h, w]: source index floor(o / scale).
    pub fn upsample_nearest2d(x: &[f64], planes: usize, h: usize, w: usize, scale: usize) -> Vec<f64> {
        let mut y = Vec::with_capacity(planes * h * w * scale * scale);
        for p in 0..planes {
            for oy in 0..h * scale {
                for ox in 0..w * scale {
                    y.push(x[(p * h + oy / scale) * w + ox / scale]);
                }
            }
        }
        y
    }
}
