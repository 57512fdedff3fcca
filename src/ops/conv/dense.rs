//! Dense convolution kernels (groups = 1; the MobileNetV3 stem): direct and
//! output-channel-tiled forward, gather input gradient, per-(co, ci) weight gradient, and the
//! transposed convolution the input-gradient gather also is. Called by `conv::conv2d` and
//! `conv_transpose::conv_transpose2d`.

use crate::error::Result;
use crate::gpu::{grid, Binding, KernelSpec, ShaderFamily};
use crate::ops::conv::shape::ConvShape;
use crate::ops::elementwise::FusedActivation;
use crate::ops::{groups_for, R, RW, T};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "conv_dense",
    concat!(
        include_str!("../../../shaders/conv_dense.wgsl"),
        include_str!("../../../shaders/lib/texel_window.wgsl"),
        include_str!("../../../shaders/lib/activation.wgsl"),
        include_str!("../../../shaders/lib/index.wgsl")
    ),
    Params,
    [ov::WG, ov::ACT, ov::KSIZE, ov::STRIDE, ov::TILES_PER_ROW, ov::OUT_H, ov::CO_GROUPS, ov::WIN_SHIFT]
);

/// The family's override constants.
pub mod ov {
    use crate::gpu::Override;
    pub use crate::gpu::WG;
    pub const ACT: Override<u32> = Override::<u32>::new("ACT");
    pub const KSIZE: Override<u32> = Override::<u32>::new("KSIZE");
    pub const STRIDE: Override<u32> = Override::<u32>::new("STRIDE");
    pub const TILES_PER_ROW: Override<u32> = Override::<u32>::new("TILES_PER_ROW");
    pub const OUT_H: Override<u32> = Override::<u32>::new("OUT_H");
    pub const CO_GROUPS: Override<u32> = Override::<u32>::new("CO_GROUPS");
    pub use crate::ops::conv::depthwise::ov::WIN_SHIFT;
}

crate::kernel_params! {
    /// Mirrors `Params` in conv_dense.wgsl.
    pub struct Params {
        pub n: u32,
        pub cin: u32,
        pub h: u32,
        pub w: u32,
        pub cout: u32,
        pub oh: u32,
        pub ow: u32,
        pub k: u32,
        pub stride: u32,
        pub pad: u32,
        pub has_bias: u32,
        pub accumulate: u32,
    }
}

pub const FORWARD: KernelSpec = KernelSpec::new(&FAMILY, "forward", &[R, R, R, RW]);
pub const FORWARD_TILED: KernelSpec = KernelSpec::new(&FAMILY, "forward_tiled", &[R, R, R, RW]);
pub const BACKWARD_INPUT: KernelSpec = KernelSpec::new(&FAMILY, "backward_input", &[R, R, RW]);
pub const BACKWARD_WEIGHT: KernelSpec = KernelSpec::new(&FAMILY, "backward_weight", &[R, R, RW]);
pub const FORWARD_ROWS: KernelSpec = KernelSpec::new(&FAMILY, "forward_rows", &[R, R, R, RW]);
pub const FORWARD_ROWS_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "forward_rows_texels", &[T, T, R, RW]);
pub const TRANSPOSED_FORWARD: KernelSpec = KernelSpec::new(&FAMILY, "transposed_forward", &[R, R, R, RW]);

const WG: usize = 64;
const CO_TILE: usize = 8;
const MAX_TAPS: usize = 49;
/// forward_rows: outputs per thread along a row, and its largest input window.
const ROW_TILE: usize = 4;
const MAX_ROW_WINDOW: usize = 16;

#[doc(hidden)]
/// Forward kernel variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DenseForwardKernel {
    /// One thread per output.
    Direct,
    /// One thread per position and 8 output channels.
    Tiled,
    /// One thread per 4 outputs of a row and 8 output channels, each input row window loaded
    /// once (falls back to `Tiled` where the window exceeds 16 inputs).
    Rows,
    /// `Rows` reading x and a K-major copy of the weights through texel mirrors (falls back
    /// to `Rows` where the device has no mirrors, Cout is not a multiple of 4, the padding
    /// exceeds 8 or an operand does not fit a mirror).
    RowsTexels,
}

fn params(s: &ConvShape, has_bias: bool, accumulate: bool) -> Params {
    Params {
        n: s.n as u32,
        cin: s.cin as u32,
        h: s.h as u32,
        w: s.w as u32,
        cout: s.cout as u32,
        oh: s.oh as u32,
        ow: s.ow as u32,
        k: s.k as u32,
        stride: s.cfg.stride as u32,
        pad: s.cfg.padding as u32,
        has_bias: has_bias as u32,
        accumulate: accumulate as u32,
    }
}

fn overrides() -> [crate::gpu::OverrideValue; 1] {
    [ov::WG.set(WG)]
}

pub fn forward(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    variant: DenseForwardKernel,
) -> Result<Tensor> {
    forward_act(x, w, bias, s, variant, FusedActivation::None)
}

/// [`forward`] with `act` applied to every output (inference only: no backward records it).
pub fn forward_act(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    variant: DenseForwardKernel,
    act: FusedActivation,
) -> Result<Tensor> {
    let y = Tensor::uninit(x.gpu(), s.output_dims())?;
    let b: Binding = bias.unwrap_or(w).binding();
    let p = params(s, bias.is_some(), false);
    let positions = s.n * s.oh * s.ow;
    let groups = s.cout.div_ceil(CO_TILE);
    let rows = matches!(variant, DenseForwardKernel::Rows | DenseForwardKernel::RowsTexels)
        && (ROW_TILE - 1) * s.cfg.stride + s.k <= MAX_ROW_WINDOW;
    // The K-major weights [Cin·k², Cout]: a tap's output channels side by side in texels.
    let w_kmajor = if rows && variant == DenseForwardKernel::RowsTexels && rows_texels_apply(x, s) {
        let wk = crate::ops::layout::transpose2d(&w.reshape([s.cout, s.cin * s.k * s.k])?)?;
        x.gpu().texels_fit(&wk.binding()).then_some(wk)
    } else {
        None
    };
    let mut overrides = vec![ov::WG.set(WG), ov::ACT.set(act as usize)];
    let (spec, threads) = match variant {
        _ if rows => {
            let tiles = s.ow.div_ceil(ROW_TILE);
            overrides.extend([
                ov::KSIZE.set(s.k),
                ov::STRIDE.set(s.cfg.stride),
                ov::TILES_PER_ROW.set(tiles),
                ov::OUT_H.set(s.oh),
                ov::CO_GROUPS.set(groups),
            ]);
            overrides.push(ov::WIN_SHIFT.set(crate::ops::conv::depthwise::window_shift(s.w, s.cfg.padding)));
            let spec = if w_kmajor.is_some() { FORWARD_ROWS_TEXELS } else { FORWARD_ROWS };
            (spec, s.n * groups * s.oh * tiles)
        }
        DenseForwardKernel::Tiled | DenseForwardKernel::Rows | DenseForwardKernel::RowsTexels => {
            (FORWARD_TILED, positions * groups)
        }
        DenseForwardKernel::Direct => (FORWARD, positions * s.cout),
    };
    x.gpu().dispatch(
        &spec,
        &overrides,
        &p,
        &[x.binding(), w_kmajor.as_ref().unwrap_or(w).binding(), b, y.binding()],
        grid(groups_for(threads, WG)),
    )?;
    Ok(y)
}

/// Whether `forward_rows_texels` can run `s` on x's device: mirrors on, Cout a multiple of 4
/// (whole texels per tap), padding within texel_window's reach (8) and x fitting a mirror.
fn rows_texels_apply(x: &Tensor, s: &ConvShape) -> bool {
    let gpu = x.gpu();
    gpu.texels() && s.cout.is_multiple_of(4) && s.cfg.padding <= 8 && gpu.texels_fit(&x.binding())
}

pub fn backward_input(g: &Tensor, w: &Tensor, s: &ConvShape, into: Option<&Tensor>) -> Result<Option<Tensor>> {
    let (dx, fresh) = crate::ops::grad_out(g.gpu(), into, [s.n, s.cin, s.h, s.w])?;
    let p = params(s, false, into.is_some());
    g.gpu().dispatch(
        &BACKWARD_INPUT,
        &overrides(),
        &p,
        &[g.binding(), w.binding(), dx.binding()],
        grid(groups_for(s.n * s.cin * s.h * s.w, WG)),
    )?;
    Ok(fresh)
}

/// The weight-gradient kernels of a dense convolution (benchmarks and tests compare them).
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DenseWeightGradKernel {
    /// One workgroup per (co, ci) pair, one position per thread step, any kernel up to 7×7.
    PerPair,
    /// The depthwise weight gradient's 4-wide tiles with constant tap loops, per pair
    /// (`conv_depthwise::dense_weight_gradient`): kernels up to 5×5.
    Tiled,
    /// `Tiled` with 4 output channels per workgroup through texel mirrors, each x window
    /// fetched once for the 4 (cout a multiple of 4; `Tiled` otherwise): the same bits.
    ChannelGroups,
}

impl DenseWeightGradKernel {
    pub fn choose(s: &ConvShape) -> Self {
        if crate::ops::conv::depthwise::weight_gradient_fits(s.k, s.cfg.stride) {
            Self::ChannelGroups
        } else {
            Self::PerPair
        }
    }
}

pub fn backward_weight(g: &Tensor, x: &Tensor, s: &ConvShape, into: Option<&Tensor>) -> Result<Option<Tensor>> {
    backward_weight_with(g, x, s, into, DenseWeightGradKernel::choose(s))
}

/// [`backward_weight`] on a chosen kernel.
pub fn backward_weight_with(
    g: &Tensor,
    x: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
    kernel: DenseWeightGradKernel,
) -> Result<Option<Tensor>> {
    if kernel != DenseWeightGradKernel::PerPair {
        let groups = kernel == DenseWeightGradKernel::ChannelGroups;
        return crate::ops::conv::depthwise::dense_weight_gradient(g, x, s, into, groups);
    }
    if s.k * s.k > MAX_TAPS {
        return Err(crate::Error::InvalidArgument(format!(
            "dense weight gradient supports kernels up to 7×7, got {}×{}",
            s.k, s.k
        )));
    }
    let (dw, fresh) = crate::ops::grad_out(g.gpu(), into, [s.cout, s.cin, s.k, s.k])?;
    let p = params(s, false, into.is_some());
    g.gpu().dispatch(
        &BACKWARD_WEIGHT,
        &overrides(),
        &p,
        &[g.binding(), x.binding(), dw.binding()],
        grid((s.cout * s.cin) as u32),
    )?;
    Ok(fresh)
}

/// y = ConvTranspose2d(x) + bias: `s` describes the convolution whose input gradient this
/// is — its output (`cout`, `oh`, `ow`) is x, its input (`cin`, `h`, `w`) is y.
pub fn transposed_forward(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, s: &ConvShape) -> Result<Tensor> {
    let y = Tensor::uninit(x.gpu(), [s.n, s.cin, s.h, s.w])?;
    let b: Binding = bias.unwrap_or(w).binding();
    x.gpu().dispatch(
        &TRANSPOSED_FORWARD,
        &overrides(),
        &params(s, bias.is_some(), false),
        &[x.binding(), w.binding(), b, y.binding()],
        grid(groups_for(s.n * s.cin * s.h * s.w, WG)),
    )?;
    Ok(y)
}
