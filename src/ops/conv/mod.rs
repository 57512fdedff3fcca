//! `conv2d` as torch.nn.functional.conv2d (NCHW, zero padding, square kernels), dispatched by
//! shape to one of three kernels: pointwise 1×1 (the GEMM, batched over images), depthwise
//! (groups = channels) and dense (groups = 1, e.g. the stem). Each path has its backward.

pub mod dense;
pub mod depthwise;
pub mod pointwise_weight;
pub mod shape;
pub mod transpose;

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::ops::elementwise::{Activation, FusedActivation};
use crate::ops::matmul::nchw::{self, PlaneTile};
use crate::ops::matmul::{Bias, Gemm, GemmKernel};
use crate::ops::{layout, reduce};

use crate::ops::output::{add_or_return, write_or_accumulate, Fresh};
use crate::tensor::Tensor;
pub use pointwise_weight::{pointwise_backward_weight, pointwise_backward_weight_with, PointwiseWeightGradKernel};
pub use shape::{output_size, Conv2dConfig, ConvPath, ConvShape, FOLD_BELOW_PIXELS};

fn folds(s: &ConvShape) -> bool {
    let hw = s.h * s.w;
    s.n > 1 && (hw < FOLD_BELOW_PIXELS || !hw.is_multiple_of(4))
}

/// C = act(A·B) over the folded layout: A K-major [K, M] (M = rows of C), B [K, cols = N·HW].
fn folded_gemm(
    a_kmajor: &Tensor,
    b_folded: &Tensor,
    (m, k, cols): (usize, usize, usize),
    bias: Option<&Tensor>,
    which: GemmKernel,
    act: FusedActivation,
) -> Result<Tensor> {
    let c = Tensor::uninit(a_kmajor.gpu(), [m, cols])?;
    let gemm = Gemm::new(m, cols, k, true, false).with_activation(act);
    gemm.run(a_kmajor, b_folded, bias.map_or(Bias::None, Bias::PerRow), &c, false, which)?;
    Ok(c)
}

#[doc(hidden)]
/// How a pointwise convolution over small planes (see [`FOLD_BELOW_PIXELS`]) puts its images
/// into one product (benchmarks compare them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SmallPlanesKernel {
    /// `gemm_planes` reads and writes NCHW in place, the images as columns of one product.
    #[default]
    InPlace,
    /// Transposes to [C, N·H·W], the vec4 GEMM, and a transpose back.
    Transposes,
}

/// Pointwise forward: Y\[n\] = W·X\[n\] (+ bias) as one batched GEMM with the weight K-major.
pub fn pointwise_forward(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    which: GemmKernel,
) -> Result<Tensor> {
    pointwise_forward_with(x, w, bias, s, which, SmallPlanesKernel::default(), FusedActivation::None)
}

#[doc(hidden)]
/// [`pointwise_forward`] with a chosen treatment of small planes and `act` applied to the
/// outputs in the GEMM's epilogue.
pub fn pointwise_forward_with(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    which: GemmKernel,
    small: SmallPlanesKernel,
    act: FusedActivation,
) -> Result<Tensor> {
    let wt = layout::transpose2d(&w.reshape([s.cout, s.cin])?)?;
    pointwise_forward_kmajor(x, &wt, bias, s, which, small, act)
}

/// [`pointwise_forward_with`] from the weight already K-major, wt [Cin, Cout].
fn pointwise_forward_kmajor(
    x: &Tensor,
    wt: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    which: GemmKernel,
    small: SmallPlanesKernel,
    act: FusedActivation,
) -> Result<Tensor> {
    let hw = s.h * s.w;
    if folds(s) && which != GemmKernel::Naive {
        if small == SmallPlanesKernel::InPlace && s.cout.is_multiple_of(4) {
            let y = Tensor::uninit(x.gpu(), s.output_dims())?;
            nchw::PlanesGemm { m: s.cout, k: s.cin, plane: hw, images: s.n, act, tile: PlaneTile::Auto }
                .run(wt, x, bias, &y, false, which)?;
            return Ok(y);
        }
        let xf = layout::swap01(x, s.n, s.cin, hw, &[s.cin, s.n * hw])?;
        let yf = folded_gemm(wt, &xf, (s.cout, s.cin, s.n * hw), bias, which, act)?;
        return layout::swap01(&yf, s.cout, s.n, hw, &s.output_dims());
    }
    let y = Tensor::uninit(x.gpu(), s.output_dims())?;
    let g = per_image_gemm(s.cout, s.cin, hw, s.n);
    g.with_activation(act).run(wt, x, bias.map_or(Bias::None, Bias::PerRow), &y, false, which)?;
    Ok(y)
}

/// The per-image product of a pointwise convolution over NCHW: C[n] [rows, hw] =
/// Aᵀ·B[n] with A K-major [depth, rows] shared by all images and B[n] [depth, hw].
fn per_image_gemm(rows: usize, depth: usize, hw: usize, images: usize) -> Gemm {
    Gemm {
        m: rows,
        n: hw,
        k: depth,
        batch: images,
        trans_a: true,
        trans_b: false,
        a_batch_stride: 0,
        b_batch_stride: depth * hw,
        c_batch_stride: rows * hw,
        sum_batches: false,
        act: FusedActivation::None,
    }
}

/// Pointwise dX\[n\] = Wᵀ·G\[n\] (W [Cout, Cin] is already K-major for this product).
pub fn pointwise_backward_input(
    g: &Tensor,
    w: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    pointwise_backward_input_with(g, w, s, into, SmallPlanesKernel::default())
}

#[doc(hidden)]
/// [`pointwise_backward_input`] with a chosen treatment of small planes.
pub fn pointwise_backward_input_with(
    g: &Tensor,
    w: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
    small: SmallPlanesKernel,
) -> Result<Option<Tensor>> {
    let hw = s.h * s.w;
    if folds(s) && small == SmallPlanesKernel::InPlace && s.cin.is_multiple_of(4) {
        let wk = w.reshape([s.cout, s.cin])?;
        return write_or_accumulate(into, g.gpu(), [s.n, s.cin, s.h, s.w], Fresh::Uninit, |dx, accumulate| {
            nchw::PlanesGemm {
                m: s.cin,
                k: s.cout,
                plane: hw,
                images: s.n,
                act: FusedActivation::None,
                tile: PlaneTile::Auto,
            }
            .run(&wk, g, None, dx, accumulate, GemmKernel::Tiled)
        });
    }
    if folds(s) {
        let gf = layout::swap01(g, s.n, s.cout, hw, &[s.cout, s.n * hw])?;
        let dxf = folded_gemm(
            &w.reshape([s.cout, s.cin])?,
            &gf,
            (s.cin, s.cout, s.n * hw),
            None,
            GemmKernel::Tiled,
            FusedActivation::None,
        )?;
        let dx = layout::swap01(&dxf, s.cin, s.n, hw, &[s.n, s.cin, s.h, s.w])?;
        return add_or_return(into, dx);
    }
    let gemm = per_image_gemm(s.cin, s.cout, hw, s.n);
    write_or_accumulate(into, g.gpu(), [s.n, s.cin, s.h, s.w], Fresh::Uninit, |dx, accumulate| {
        gemm.run(w, g, Bias::None, dx, accumulate, GemmKernel::Tiled)
    })
}

/// Bias gradient of any convolution: Σ over images and positions, per output channel.
pub fn bias_backward(g: &Tensor, s: &ConvShape, into: Option<&Tensor>) -> Result<Option<Tensor>> {
    // Sum the positions of each (n, c) plane, then the images.
    let per_plane = reduce::sum_axis_into(g, s.n * s.cout, s.oh * s.ow, 1, 1.0, None)?.unwrap();
    reduce::sum_axis_into(&per_plane, 1, s.n, s.cout, 1.0, into)
}

struct Conv2dBackward {
    shape: ConvShape,
    has_bias: bool,
}

impl Backward for Conv2dBackward {
    fn name(&self) -> &'static str {
        match self.shape.path {
            ConvPath::Pointwise => "conv2d (pointwise)",
            ConvPath::Depthwise => "conv2d (depthwise)",
            ConvPath::Dense => "conv2d (dense)",
        }
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let (x, w) = (&inputs[0], &inputs[1]);
        let s = &self.shape;
        grads.accumulate_with(x, |into| match s.path {
            ConvPath::Pointwise => pointwise_backward_input(g, w, s, into),
            ConvPath::Depthwise => depthwise::backward_input(g, w, s, into),
            ConvPath::Dense => dense::backward_input(g, w, s, into),
        })?;
        grads.accumulate_with(w, |into| match s.path {
            ConvPath::Pointwise => pointwise_backward_weight(g, x, s, into),
            ConvPath::Depthwise => depthwise::backward_weight(g, x, s, into),
            ConvPath::Dense => dense::backward_weight(g, x, s, into),
        })?;
        if self.has_bias {
            grads.accumulate_with(&inputs[2], |into| bias_backward(g, s, into))?;
        }
        Ok(())
    }
}

#[doc(hidden)]
/// The forward kernels of a dense convolution (benchmarks and tests compare them).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DenseConvKernel {
    Direct,
    /// 8 output channels per thread (`dense::forward_tiled`).
    Tiled,
    /// 4 outputs of a row × 8 output channels per thread (`dense::forward_rows`).
    Rows,
    /// `Rows` through texel mirrors, the weights K-major (`dense::forward_rows_texels`;
    /// `Rows` where that does not apply).
    RowsTexels,
    /// im2col into [N, Cin·k², OH, OW], then the pointwise GEMM with the weight as
    /// [Cout, Cin·k²]: the GEMM's tiles instead of a scalar loop per output.
    Im2colGemm,
}

impl DenseConvKernel {
    /// im2col + GEMM where the GEMM has rows and depth to fill its tiles (Cout ≥ 32, Cin·k² ≥
    /// 64) and the patches fit (`resample::patches_fit`); the direct kernel
    /// below 8 output channels (the tiled ones compute 8 and keep fewer); the row-tiled
    /// kernel otherwise (the MobileNetV3 stem, 16 output channels), through texel mirrors where
    /// the device has them.
    pub fn choose(gpu: &crate::gpu::Gpu, s: &ConvShape) -> DenseConvKernel {
        let patches = s.n * s.cin * s.k * s.k * s.oh * s.ow;
        if s.cout >= 32 && s.cin * s.k * s.k >= 64 && crate::ops::resample::patches_fit(gpu, patches) {
            DenseConvKernel::Im2colGemm
        } else if s.cout < 8 {
            DenseConvKernel::Direct
        } else if gpu.texels() {
            DenseConvKernel::RowsTexels
        } else {
            DenseConvKernel::Rows
        }
    }
}

#[doc(hidden)]
/// A dense convolution's forward on a chosen kernel, `act` applied to its outputs.
pub fn dense_forward_with(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    which: DenseConvKernel,
    act: FusedActivation,
) -> Result<Tensor> {
    match which {
        DenseConvKernel::Direct => dense::forward_act(x, w, bias, s, dense::DenseForwardKernel::Direct, act),
        DenseConvKernel::Tiled => dense::forward_act(x, w, bias, s, dense::DenseForwardKernel::Tiled, act),
        DenseConvKernel::Rows => dense::forward_act(x, w, bias, s, dense::DenseForwardKernel::Rows, act),
        DenseConvKernel::RowsTexels => dense::forward_act(x, w, bias, s, dense::DenseForwardKernel::RowsTexels, act),
        DenseConvKernel::Im2colGemm => {
            let depth = s.cin * s.k * s.k;
            let patches = crate::ops::resample::im2col(x, s)?;
            let ps = ConvShape::pointwise(s.n, depth, s.oh, s.ow, s.cout);
            let w_rows = w.reshape([s.cout, depth, 1, 1])?;
            pointwise_forward_with(&patches, &w_rows, bias, &ps, GemmKernel::Tiled, SmallPlanesKernel::default(), act)
        }
    }
}

/// The forward kernels of `s`'s path, `act` applied to the outputs.
fn forward_kernels(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    act: FusedActivation,
) -> Result<Tensor> {
    match s.path {
        ConvPath::Pointwise => {
            pointwise_forward_with(x, w, bias, s, GemmKernel::Tiled, SmallPlanesKernel::default(), act)
        }
        ConvPath::Depthwise => {
            depthwise::forward_act(x, w, bias, s, depthwise::DepthwiseForwardKernel::default_for(x.gpu()), act)
        }
        ConvPath::Dense => dense_forward_with(x, w, bias, s, DenseConvKernel::choose(x.gpu(), s), act),
    }
}

/// act(conv2d(x)) with the activation applied where the convolution stores its outputs, one
/// pass over them fewer than [`conv2d`] then the activation (inference: no backward).
pub fn conv2d_activation(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    cfg: Conv2dConfig,
    activation: Option<Activation>,
) -> Result<Tensor> {
    let mut inputs = vec![x, w];
    inputs.extend(bias);
    crate::ops::inference_only("conv2d_activation", &inputs)?;
    x.check_same_gpu(w, "conv2d")?;
    let s = ConvShape::new(x, w, bias, cfg)?;
    forward_kernels(x, w, bias, &s, FusedActivation::of(activation)?)
}

/// The pointwise convolution of x [N, Cin, H, W] by the K-major weight wt [Cin, Cout] (a
/// folded batch norm's `batchnorm::fold::fold_into_pointwise_kmajor`), `activation` applied where
/// the GEMM stores: inference only, no transpose of the weight.
pub fn pointwise_kmajor_activation(
    x: &Tensor,
    wt: &Tensor,
    bias: Option<&Tensor>,
    activation: Option<Activation>,
) -> Result<Tensor> {
    let s = kmajor_shape("pointwise_kmajor_activation", x, wt, bias, &[])?;
    let act = FusedActivation::of(activation)?;
    pointwise_forward_kmajor(x, wt, bias, &s, GemmKernel::Tiled, SmallPlanesKernel::default(), act)
}

/// The pointwise shape of x and a K-major weight, the operands checked (inference only).
fn kmajor_shape(
    op: &'static str,
    x: &Tensor,
    wt: &Tensor,
    bias: Option<&Tensor>,
    more: &[&Tensor],
) -> Result<ConvShape> {
    let mut inputs = vec![x, wt];
    inputs.extend(bias);
    inputs.extend(more);
    crate::ops::inference_only(op, &inputs)?;
    x.check_same_gpu(wt, op)?;
    match (x.dims(), wt.dims()) {
        ([n, c, h, w], [cin, cout]) if c == cin => {
            if let Some(b) = bias {
                crate::tensor::expect_shape(op, "bias", b, &[*cout])?;
            }
            Ok(ConvShape::pointwise(*n, *c, *h, *w, *cout))
        }
        _ => Err(Error::shape(op, format!("x {} and K-major weight {} do not chain", x.shape(), wt.shape()))),
    }
}

/// `into += conv(x)` for the pointwise convolution by the K-major weight wt [Cin, Cout], in
/// the GEMM's epilogue (an inverted-residual block's projection and its skip connection in
/// one pass at inference; the same f32 operations as the convolution and then the add).
/// Returns false, leaving `into` untouched, for small planes whose Cout is not a multiple
/// of 4 (the GEMM cannot accumulate there in place).
pub fn pointwise_kmajor_add_into(x: &Tensor, wt: &Tensor, bias: Option<&Tensor>, into: &Tensor) -> Result<bool> {
    let s = kmajor_shape("pointwise_kmajor_add_into", x, wt, bias, &[into])?;
    crate::tensor::expect_shape("pointwise_kmajor_add_into", "into", into, &s.output_dims())?;
    if folds(&s) && !s.cout.is_multiple_of(4) {
        return Ok(false);
    }
    let hw = s.h * s.w;
    if folds(&s) {
        let none = FusedActivation::None;
        nchw::PlanesGemm { m: s.cout, k: s.cin, plane: hw, images: s.n, act: none, tile: PlaneTile::Auto }.run(
            wt,
            x,
            bias,
            into,
            true,
            GemmKernel::Tiled,
        )?;
        return Ok(true);
    }
    let g = per_image_gemm(s.cout, s.cin, hw, s.n);
    g.run(wt, x, bias.map_or(Bias::None, Bias::PerRow), into, true, GemmKernel::Tiled)?;
    Ok(true)
}

/// 2-D convolution: x [N, Cin, H, W], weight [Cout, Cin/groups, k, k], optional bias \[Cout\].
pub fn conv2d(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, cfg: Conv2dConfig) -> Result<Tensor> {
    x.check_same_gpu(w, "conv2d")?;
    let s = ConvShape::new(x, w, bias, cfg)?;
    let y = forward_kernels(x, w, bias, &s, FusedActivation::None)?;
    let mut inputs = vec![x, w];
    if let Some(b) = bias {
        inputs.push(b);
    }
    Ok(record(y, &inputs, || Box::new(Conv2dBackward { shape: s, has_bias: bias.is_some() })))
}

/// [`conv2d`] of a pointwise convolution without bias whose GEMM also writes each output
/// channel's partial statistics, for the training-mode batch norm after it
/// (`batchnorm::batch_norm_activation_from_partials`): one pass over the activations fewer.
/// None where no such kernel applies (`matmul::stats`); the caller then runs [`conv2d`].
pub fn conv2d_with_stats(
    x: &Tensor,
    w: &Tensor,
    cfg: Conv2dConfig,
) -> Result<Option<(Tensor, crate::ops::matmul::stats::ChannelPartials)>> {
    x.check_same_gpu(w, "conv2d")?;
    let s = ConvShape::new(x, w, None, cfg)?;
    let Some((y, partials)) = crate::ops::matmul::stats::pointwise_forward(x, w, &s)? else { return Ok(None) };
    Ok(Some((record(y, &[x, w], || Box::new(Conv2dBackward { shape: s, has_bias: false })), partials)))
}

/// f64 reference of conv2d (any groups), for tests and benchmarks.
pub mod reference {
    use super::ConvShape;

    /// Calls `tap(y, x, w)` with the flat output, input and weight indices of every product
    /// of the convolution (zero padding skipped).
    fn for_each_tap(s: &ConvShape, mut tap: impl FnMut(usize, usize, usize)) {
        let g = s.cfg.groups;
        let (cin_g, cout_g) = (s.cin / g, s.cout / g);
        for n in 0..s.n {
            for co in 0..s.cout {
                for oy in 0..s.oh {
                    for ox in 0..s.ow {
                        let yi = ((n * s.cout + co) * s.oh + oy) * s.ow + ox;
                        for cig in 0..cin_g {
                            let ci = (co / cout_g) * cin_g + cig;
                            for ky in 0..s.k {
                                let iy = (oy * s.cfg.stride + ky) as isize - s.cfg.padding as isize;
                                if iy < 0 || iy >= s.h as isize {
                                    continue;
                                }
                                for kx in 0..s.k {
                                    let ix = (ox * s.cfg.stride + kx) as isize - s.cfg.padding as isize;
                                    if ix < 0 || ix >= s.w as isize {
                                        continue;
                                    }
                                    let xi = ((n * s.cin + ci) * s.h + iy as usize) * s.w + ix as usize;
                                    tap(yi, xi, ((co * cin_g + cig) * s.k + ky) * s.k + kx);
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    pub fn conv2d(x: &[f64], w: &[f64], bias: Option<&[f64]>, s: &ConvShape) -> Vec<f64> {
        let plane = s.oh * s.ow;
        let mut y: Vec<f64> =
            (0..s.n * s.cout * plane).map(|i| bias.map_or(0.0, |b| b[(i / plane) % s.cout])).collect();
        for_each_tap(s, |yi, xi, wi| y[yi] += x[xi] * w[wi]);
        y
    }

    /// Gradients (dx, dw, db) of Σ dy ∘ conv2d(x, w, b).
    pub fn conv2d_backward(x: &[f64], w: &[f64], dy: &[f64], s: &ConvShape) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let mut dx = vec![0.0; x.len()];
        let mut dw = vec![0.0; w.len()];
        let plane = s.oh * s.ow;
        let mut db = vec![0.0; s.cout];
        for (i, g) in dy.iter().enumerate() {
            db[(i / plane) % s.cout] += g;
        }
        for_each_tap(s, |yi, xi, wi| {
            dx[xi] += dy[yi] * w[wi];
            dw[wi] += dy[yi] * x[xi];
        });
        (dx, dw, db)
    }
}
