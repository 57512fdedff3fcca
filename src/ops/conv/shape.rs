//! The checked shape of one convolution and which kernel it runs on: shared by `conv`
//! (dispatch and backward) and the two kernel launchers it calls.

use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// Below this many pixels per image (or when H·W is not a multiple of 4), pointwise
/// convolutions fold the images into the GEMM's N: [N, C, HW] → [C, N·HW] and back. Per-image
/// GEMMs of a 3×6 map fill a 64×128 tile to 14 %; folded, 16 images fill it, and the vec4
/// kernel applies. Above it the two extra copies cost more than the better tiles save.
pub const FOLD_BELOW_PIXELS: usize = 1024;

/// Stride, zero padding and groups of a convolution (square kernels, as in MobileNetV3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dConfig {
    pub stride: usize,
    pub padding: usize,
    pub groups: usize,
}

impl Default for Conv2dConfig {
    fn default() -> Self {
        Conv2dConfig { stride: 1, padding: 0, groups: 1 }
    }
}

/// Which kernel a convolution runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvPath {
    Pointwise,
    Depthwise,
    Dense,
}

/// PyTorch's output size: ⌊(in + 2·pad − k) / stride⌋ + 1.
pub fn output_size(input: usize, kernel: usize, stride: usize, padding: usize) -> Result<usize> {
    if stride == 0 {
        return Err(Error::InvalidArgument("convolution stride must be at least 1".into()));
    }
    let padded = input + 2 * padding;
    if padded < kernel {
        return Err(Error::shape(
            "conv2d",
            format!("input size {input} with padding {padding} is smaller than the kernel {kernel}"),
        ));
    }
    Ok((padded - kernel) / stride + 1)
}

/// Checked dimensions of one convolution.
#[derive(Clone, Copy, Debug)]
pub struct ConvShape {
    pub n: usize,
    pub cin: usize,
    pub h: usize,
    pub w: usize,
    pub cout: usize,
    pub k: usize,
    pub oh: usize,
    pub ow: usize,
    pub cfg: Conv2dConfig,
    pub path: ConvPath,
}

impl ConvShape {
    /// Validates x [N, Cin, H, W], weight [Cout, Cin/groups, k, k] and bias \[Cout\].
    pub fn new(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, cfg: Conv2dConfig) -> Result<ConvShape> {
        let (n, cin, h, wd) = match x.dims() {
            [n, c, h, w] => (*n, *c, *h, *w),
            _ => return Err(Error::shape("conv2d", format!("input must be [N, C, H, W], got {}", x.shape()))),
        };
        let (cout, wcin, kh, kw) = match w.dims() {
            [a, b, c, d] => (*a, *b, *c, *d),
            _ => {
                return Err(Error::shape(
                    "conv2d",
                    format!("weight must be [Cout, Cin/groups, k, k], got {}", w.shape()),
                ))
            }
        };
        if kh != kw {
            return Err(Error::shape("conv2d", format!("only square kernels are supported, weight {}", w.shape())));
        }
        let g = cfg.groups;
        if g == 0 || cin % g != 0 || cout % g != 0 || wcin * g != cin {
            return Err(Error::shape(
                "conv2d",
                format!(
                    "input {} and weight {} do not fit groups = {g} (weight dim 1 must be Cin / groups)",
                    x.shape(),
                    w.shape()
                ),
            ));
        }
        let path = if g == 1 && kh == 1 && cfg.stride == 1 && cfg.padding == 0 {
            ConvPath::Pointwise
        } else if g == 1 {
            ConvPath::Dense
        } else if g == cin && cout == cin {
            ConvPath::Depthwise
        } else {
            return Err(Error::InvalidArgument(format!(
                "conv2d: groups = {g} with {cin} input and {cout} output channels is neither dense nor depthwise"
            )));
        };
        if let Some(b) = bias {
            if b.dims() != [cout] {
                return Err(Error::shape("conv2d", format!("bias {} for {cout} output channels", b.shape())));
            }
        }
        let oh = output_size(h, kh, cfg.stride, cfg.padding)?;
        let ow = output_size(wd, kh, cfg.stride, cfg.padding)?;
        Ok(ConvShape { n, cin, h, w: wd, cout, k: kh, oh, ow, cfg, path })
    }

    /// The 1×1 convolution of `cin` channels at h × w to `cout` channels.
    pub fn pointwise(n: usize, cin: usize, h: usize, w: usize, cout: usize) -> ConvShape {
        let cfg = Conv2dConfig::default();
        ConvShape { n, cin, h, w, cout, k: 1, oh: h, ow: w, cfg, path: ConvPath::Pointwise }
    }

    pub fn output_dims(&self) -> [usize; 4] {
        [self.n, self.cout, self.oh, self.ow]
    }
}
