//! torch.nn.ConvTranspose2d (groups = 1, square kernels, no dilation) for inference: the
//! fast-neural-style network's upsampling layers. The kernel is the dense convolution's
//! input-gradient gather with a bias (`conv_dense::transposed_forward`).

use crate::error::{Error, Result};
use crate::ops::conv::shape::{ConvPath, ConvShape};
use crate::ops::conv::Conv2dConfig;
use crate::tensor::Tensor;

/// Stride, zero padding and output padding of a transposed convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTranspose2dConfig {
    pub stride: usize,
    pub padding: usize,
    /// Extra rows and columns at the bottom and right (PyTorch's `output_padding`), < stride.
    pub output_padding: usize,
}

/// PyTorch's output size: (in − 1)·stride − 2·pad + k + output_padding.
pub fn output_size(input: usize, kernel: usize, cfg: ConvTranspose2dConfig) -> Result<usize> {
    let full = input.checked_sub(1).map(|i| i * cfg.stride + kernel + cfg.output_padding);
    full.and_then(|f| f.checked_sub(2 * cfg.padding)).filter(|&s| s > 0).ok_or_else(|| {
        Error::shape(
            "conv_transpose2d",
            format!("input size {input} with kernel {kernel} and padding {} leaves no output", cfg.padding),
        )
    })
}

fn dims4(t: &Tensor, what: &str) -> Result<[usize; 4]> {
    match t.dims() {
        [a, b, c, d] => Ok([*a, *b, *c, *d]),
        _ => Err(Error::shape("conv_transpose2d", format!("{what} must have 4 dimensions, got {}", t.shape()))),
    }
}

/// Checks x [N, Cin, H, W], weight [Cin, Cout, k, k] and bias [Cout]; returns the shape of
/// the convolution whose input gradient the transposed convolution is.
fn checked_shape(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, cfg: ConvTranspose2dConfig) -> Result<ConvShape> {
    let [n, cin, h, wd] = dims4(x, "input")?;
    let [wcin, cout, kh, kw] = dims4(w, "weight [Cin, Cout, k, k]")?;
    if wcin != cin || kh != kw {
        return Err(Error::shape(
            "conv_transpose2d",
            format!("weight {} does not fit input {} (want [{cin}, Cout, k, k], square k)", w.shape(), x.shape()),
        ));
    }
    if cfg.stride == 0 || cfg.output_padding >= cfg.stride {
        return Err(Error::InvalidArgument(format!(
            "conv_transpose2d: stride {} must be at least 1 and above output_padding {}",
            cfg.stride, cfg.output_padding
        )));
    }
    if let Some(b) = bias {
        if b.dims() != [cout] {
            return Err(Error::shape("conv_transpose2d", format!("bias {} for {cout} output channels", b.shape())));
        }
    }
    Ok(ConvShape {
        n,
        cin: cout,
        h: output_size(h, kh, cfg)?,
        w: output_size(wd, kh, cfg)?,
        cout: cin,
        k: kh,
        oh: h,
        ow: wd,
        cfg: Conv2dConfig { stride: cfg.stride, padding: cfg.padding, groups: 1 },
        path: ConvPath::Dense,
    })
}

#[doc(hidden)]
/// The kernels of a transposed convolution (benchmarks and tests compare them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TransposedConvKernel {
    /// One thread per output, a loop over the inputs that reach it.
    Gather,
    /// The patches of every output (zeros where stride does not divide) and the pointwise
    /// GEMM: s² times the multiplications, on the GEMM's tiles.
    Im2colGemm,
}

impl TransposedConvKernel {
    /// The GEMM where its rows pay for the patches (≥ 64 output channels: 1.5× at 128 → 64 on
    /// lavapipe, no gain at 64 → 32, benches/style.rs) and the patches fit
    /// (`resample::patches_fit`); the gather otherwise.
    pub fn choose(gpu: &crate::gpu::Gpu, s: &ConvShape) -> TransposedConvKernel {
        let patches = s.n * s.cout * s.k * s.k * s.h * s.w;
        if s.cin >= 64 && s.cout * s.k * s.k >= 64 && crate::ops::resample::patches_fit(gpu, patches) {
            TransposedConvKernel::Im2colGemm
        } else {
            TransposedConvKernel::Gather
        }
    }
}

/// ConvTranspose2d(x): [N, Cin, H, W] → [N, Cout, (H − 1)·s − 2p + k + op, …]. Inference
/// only (no autograd node; refused on tensors that require gradients).
pub fn conv_transpose2d(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, cfg: ConvTranspose2dConfig) -> Result<Tensor> {
    crate::ops::inference_only("conv_transpose2d", &[x, w])?;
    let s = checked_shape(x, w, bias, cfg)?;
    run(x, w, bias, &s, TransposedConvKernel::choose(x.gpu(), &s))
}

#[doc(hidden)]
/// [`conv_transpose2d`] on a chosen kernel.
pub fn conv_transpose2d_with(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    cfg: ConvTranspose2dConfig,
    which: TransposedConvKernel,
) -> Result<Tensor> {
    crate::ops::inference_only("conv_transpose2d", &[x, w])?;
    run(x, w, bias, &checked_shape(x, w, bias, cfg)?, which)
}

fn run(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, s: &ConvShape, which: TransposedConvKernel) -> Result<Tensor> {
    match which {
        TransposedConvKernel::Gather => crate::ops::conv::dense::transposed_forward(x, w, bias, s),
        TransposedConvKernel::Im2colGemm => {
            // Here s.cout is the input's channels, s.cin the output's (see checked_shape).
            let depth = s.cout * s.k * s.k;
            let patches = crate::ops::resample::im2col_transposed(x, s)?;
            let taps = s.k * s.k;
            let w_rows = crate::ops::layout::swap01(w, s.cout, s.cin, taps, &[s.cin, depth, 1, 1])?;
            let ps = ConvShape::pointwise(s.n, depth, s.h, s.w, s.cin);
            crate::ops::conv::pointwise_forward(&patches, &w_rows, bias, &ps, crate::ops::matmul::GemmKernel::Tiled)
        }
    }
}

pub mod reference {
    use super::ConvTranspose2dConfig;

    /// Scatter form (each input spreads into the outputs it touches), in f64: independent of
    /// the kernel's gather. x [n, cin, h, w], w [cin, cout, k, k].
    pub fn conv_transpose2d(
        x: &[f64],
        w: &[f64],
        bias: Option<&[f64]>,
        (n, cin, h, wd): (usize, usize, usize, usize),
        cout: usize,
        k: usize,
        cfg: ConvTranspose2dConfig,
    ) -> (Vec<f64>, usize, usize) {
        let oh = (h - 1) * cfg.stride + k + cfg.output_padding - 2 * cfg.padding;
        let ow = (wd - 1) * cfg.stride + k + cfg.output_padding - 2 * cfg.padding;
        let mut y = vec![0.0; n * cout * oh * ow];
        for b in 0..n {
            for co in 0..cout {
                let v = bias.map_or(0.0, |bs| bs[co]);
                y[(b * cout + co) * oh * ow..(b * cout + co + 1) * oh * ow].fill(v);
            }
            for ci in 0..cin {
                for iy in 0..h {
                    for ix in 0..wd {
                        let xv = x[((b * cin + ci) * h + iy) * wd + ix];
                        for co in 0..cout {
                            for ky in 0..k {
                                let oy = (iy * cfg.stride + ky) as isize - cfg.padding as isize;
                                for kx in 0..k {
                                    let ox = (ix * cfg.stride + kx) as isize - cfg.padding as isize;
                                    if oy < 0 || ox < 0 || oy as usize >= oh || ox as usize >= ow {
                                        continue;
                                    }
                                    let wi = ((ci * cout + co) * k + ky) * k + kx;
                                    y[((b * cout + co) * oh + oy as usize) * ow + ox as usize] += xv * w[wi];
                                }
                            }
                        }
                    }
                }
            }
        }
        (y, oh, ow)
    }
}
