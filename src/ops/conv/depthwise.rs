//! Depthwise convolution kernels (groups = channels): direct and row-tiled forward, gather
//! input gradient, per-channel weight gradient. Called by `conv::conv2d`.

use crate::error::Result;
use crate::gpu::{grid, Binding, KernelSpec, ShaderFamily};
use crate::ops::conv::shape::ConvShape;
use crate::ops::elementwise::FusedActivation;
use crate::ops::{groups_for, R, RW, T};
use crate::tensor::Tensor;

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "conv_depthwise",
    concat!(
        include_str!("../../../shaders/conv_depthwise/forward.wgsl"),
        include_str!("../../../shaders/conv_depthwise/backward_input.wgsl"),
        include_str!("../../../shaders/conv_depthwise/backward_weight.wgsl"),
        include_str!("../../../shaders/lib/texel_window.wgsl"),
        include_str!("../../../shaders/lib/activation.wgsl"),
        include_str!("../../../shaders/lib/index.wgsl")
    ),
    Params,
    [
        ov::WG,
        ov::TILES_PER_ROW,
        ov::OUT_H,
        ov::CHANNELS,
        ov::STRIDE,
        ov::KSIZE,
        ov::IN_W,
        ov::IN_H,
        ov::FLIP,
        ov::DENSE_CIN,
        ov::ACT,
        ov::FWD_TILE,
        ov::PAD,
        ov::W_TILE,
        ov::WIN_SHIFT,
        ov::CO_TILE
    ]
);

/// The family's override constants.
pub mod ov {
    use crate::gpu::Override;
    pub use crate::gpu::WG;
    pub const TILES_PER_ROW: Override<u32> = Override::<u32>::new("TILES_PER_ROW");
    pub const OUT_H: Override<u32> = Override::<u32>::new("OUT_H");
    pub const CHANNELS: Override<u32> = Override::<u32>::new("CHANNELS");
    pub const STRIDE: Override<u32> = Override::<u32>::new("STRIDE");
    pub const KSIZE: Override<u32> = Override::<u32>::new("KSIZE");
    pub const IN_W: Override<u32> = Override::<u32>::new("IN_W");
    pub const IN_H: Override<u32> = Override::<u32>::new("IN_H");
    pub const FLIP: Override<bool> = Override::<bool>::new("FLIP");
    pub const DENSE_CIN: Override<u32> = Override::<u32>::new("DENSE_CIN");
    pub const ACT: Override<u32> = Override::<u32>::new("ACT");
    pub const FWD_TILE: Override<u32> = Override::<u32>::new("FWD_TILE");
    pub const W_TILE: Override<u32> = Override::<u32>::new("W_TILE");
    pub const PAD: Override<u32> = Override::<u32>::new("PAD");
    pub const WIN_SHIFT: Override<u32> = Override::<u32>::new("WIN_SHIFT");
    pub const CO_TILE: Override<u32> = Override::<u32>::new("CO_TILE");
}

/// texel_window's WIN_SHIFT for windows that start `pad` before a multiple of 4 in rows
/// `width` wide: every start ≡ −pad (mod 4) where the rows (and so the planes) are whole
/// texels; 4 (computed per window) otherwise.
pub(crate) fn window_shift(width: usize, pad: usize) -> usize {
    if width.is_multiple_of(4) {
        (4 - pad % 4) % 4
    } else {
        4
    }
}

crate::kernel_params! {
    /// Mirrors `Params` in shaders/conv_depthwise/forward.wgsl.
    pub struct Params {
        pub n: u32,
        pub c: u32,
        pub h: u32,
        pub w: u32,
        pub oh: u32,
        pub ow: u32,
        pub k: u32,
        pub stride: u32,
        pub pad: u32,
        pub has_bias: u32,
        pub accumulate: u32,
        pub _pad: [u32; 5],
    }
}

pub const FORWARD: KernelSpec = KernelSpec::new(&FAMILY, "forward", &[R, R, R, RW]);
pub const FORWARD_TILED: KernelSpec = KernelSpec::new(&FAMILY, "forward_tiled", &[R, R, R, RW]);
pub const FORWARD_TILED_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "forward_tiled_texels", &[T, T, R, RW]);
pub const BACKWARD_INPUT: KernelSpec = KernelSpec::new(&FAMILY, "backward_input", &[R, R, RW]);
pub const BACKWARD_INPUT_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "backward_input_texels", &[T, T, RW]);
pub const BACKWARD_WEIGHT: KernelSpec = KernelSpec::new(&FAMILY, "backward_weight", &[R, R, RW]);
pub const BACKWARD_WEIGHT_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "backward_weight_texels", &[T, T, RW]);
pub const DENSE_WEIGHT_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "dense_weight_texels", &[T, T, RW]);

const WG: usize = 64;
/// Outputs per thread of the 4-wide tiled kernels (forward_tiled's FWD_TILE and
/// backward_weight's W_TILE default); MAX_WINDOW bounds backward_weight's window at that
/// width (the shader's window arrays hold MAX_FWD_WINDOW ≥ MAX_WINDOW).
const TILE: usize = 4;
/// backward_weight's wide items (W_TILE = 8 or 16), used where `weight_gradient_tile` allows.
const WIDE_W_TILE: usize = 8;
const WIDEST_W_TILE: usize = 16;
/// Output rows from which the depthwise weight gradient takes items of 16.
pub const WIDEST_W_TILE_FROM: usize = 48;
const MAX_WINDOW: usize = 16;
/// Largest kernel of backward_weight (MAX_TAPS = 25).
const MAX_TAPS: usize = 25;
/// Output channels per workgroup of `dense_weight_texels` (its CO_TILE ≤ MAX_CO_TILE).
pub const DENSE_CO_TILE: usize = 4;

#[doc(hidden)]
/// Forward kernel variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthwiseForwardKernel {
    /// One thread per output.
    Direct,
    /// Four outputs of a row per thread, the input window reused from registers.
    Tiled,
    /// Eight outputs of a row per thread (each window load serves twice the outputs).
    Tiled8,
    /// `Tiled8` reading x through a texel mirror (`gpu::texels`), each window from aligned
    /// texels; `Tiled8` where the device has no mirrors or x does not fit one.
    Tiled8Texels,
    /// `Tiled8Texels` with 16 outputs per thread where the window (15·stride + k ≤ 36) fits:
    /// a 3×3 stride-1 row's 16 outputs from 6 texels instead of twice 4 (strides 1 and 2 up
    /// to 5×5).
    Tiled16Texels,
    /// The texel kernel with its outputs per thread fitted to the row ([`row_fitted_tile`]):
    /// an 11-pixel row in one tile of 12 and a 6-pixel row in one of 8, where 16 would compute
    /// 5 or 10 outputs only to discard them.
    RowFitTexels,
}

impl DepthwiseForwardKernel {
    /// Every variant, simplest first (tests and benchmarks compare them all).
    pub const ALL: [DepthwiseForwardKernel; 6] = [
        DepthwiseForwardKernel::Direct,
        DepthwiseForwardKernel::Tiled,
        DepthwiseForwardKernel::Tiled8,
        DepthwiseForwardKernel::Tiled8Texels,
        DepthwiseForwardKernel::Tiled16Texels,
        DepthwiseForwardKernel::RowFitTexels,
    ];

    /// Outputs per thread of the tiled variants for a k-wide kernel at `stride` on output
    /// rows `ow` wide.
    fn tile(self, stride: usize, k: usize, ow: usize) -> usize {
        match self {
            DepthwiseForwardKernel::RowFitTexels => row_fitted_tile(ow, stride, k),
            DepthwiseForwardKernel::Tiled16Texels if window_fits(16, stride, k) => 16,
            DepthwiseForwardKernel::Tiled8
            | DepthwiseForwardKernel::Tiled8Texels
            | DepthwiseForwardKernel::Tiled16Texels => 8,
            _ => TILE,
        }
    }

    fn texels(self) -> bool {
        matches!(
            self,
            DepthwiseForwardKernel::Tiled8Texels
                | DepthwiseForwardKernel::Tiled16Texels
                | DepthwiseForwardKernel::RowFitTexels
        )
    }

    /// The default: texels where the device has them on, else `Tiled8`.
    pub fn default_for(gpu: &crate::Gpu) -> DepthwiseForwardKernel {
        if gpu.texels() {
            DepthwiseForwardKernel::RowFitTexels
        } else {
            DepthwiseForwardKernel::Tiled8
        }
    }
}

/// `forward_tiled`, or its texel twin where `texels` asks and `x` fits a mirror.
fn tiled_spec(x: &Tensor, w: &Tensor, texels: bool) -> KernelSpec {
    if texels && x.gpu().texels_fit(&x.binding()) && x.gpu().texels_fit(&w.binding()) {
        FORWARD_TILED_TEXELS
    } else {
        FORWARD_TILED
    }
}

/// Largest input window of `forward_tiled` (MAX_FWD_WINDOW in the shader).
const MAX_FWD_WINDOW: usize = 36;

/// Largest kernel of `forward_tiled` (MAX_FWD_TAPS = 49 in the shader: up to 7×7).
const MAX_FWD_TAPS: usize = 49;

/// Whether `forward_tiled` with `tile` outputs per thread holds a k-wide kernel at `stride`.
fn window_fits(tile: usize, stride: usize, k: usize) -> bool {
    (tile - 1) * stride + k <= MAX_FWD_WINDOW && k * k <= MAX_FWD_TAPS
}

/// `forward_tiled`'s outputs per thread for rows of `ow` outputs: the narrowest of 4, 8, 12
/// and 16 that covers a row in as few threads as the widest whose window fits, so a thread
/// computes no more outputs past the row's end than it must (a 6-pixel row: one tile of 8,
/// not of 16; an 11-pixel row: one of 12; 22: two of 12; 43: three of 16).
pub fn row_fitted_tile(ow: usize, stride: usize, k: usize) -> usize {
    let fitting = || FWD_TILES.into_iter().filter(|&t| window_fits(t, stride, k));
    let Some(widest) = fitting().next_back() else { return TILE };
    fitting().find(|&t| ow.div_ceil(t) == ow.div_ceil(widest)).unwrap_or(widest)
}

/// The widths `forward_tiled` is specialised for (its FWD_TILE), narrowest first.
const FWD_TILES: [usize; 4] = [4, 8, 12, 16];

fn params(s: &ConvShape, has_bias: bool, accumulate: bool) -> Params {
    Params {
        n: s.n as u32,
        c: s.cin as u32,
        h: s.h as u32,
        w: s.w as u32,
        oh: s.oh as u32,
        ow: s.ow as u32,
        k: s.k as u32,
        stride: s.cfg.stride as u32,
        pad: s.cfg.padding as u32,
        has_bias: has_bias as u32,
        accumulate: accumulate as u32,
        _pad: [0; 5],
    }
}

fn overrides() -> [crate::gpu::OverrideValue; 1] {
    [ov::WG.set(WG)]
}

/// y = depthwise(x, w) (+ bias); the tiled variant falls back to direct for windows that do
/// not fit its registers.
pub fn forward(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    variant: DepthwiseForwardKernel,
) -> Result<Tensor> {
    forward_act(x, w, bias, s, variant, FusedActivation::None)
}

/// [`forward`] with `act` applied to every output (inference only: no backward records it).
pub fn forward_act(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    s: &ConvShape,
    variant: DepthwiseForwardKernel,
    act: FusedActivation,
) -> Result<Tensor> {
    let y = Tensor::uninit(x.gpu(), s.output_dims())?;
    let b: Binding = bias.unwrap_or(w).binding();
    let p = params(s, bias.is_some(), false);
    let tile = variant.tile(s.cfg.stride, s.k, s.ow);
    let tiled = variant != DepthwiseForwardKernel::Direct && window_fits(tile, s.cfg.stride, s.k);
    let (spec, threads) = if tiled {
        (tiled_spec(x, w, variant.texels()), s.n * s.cin * s.oh * s.ow.div_ceil(tile))
    } else {
        (FORWARD, s.n * s.cin * s.oh * s.ow)
    };
    let mut specialised =
        if tiled { tiled_overrides(s.k, s.cfg.stride, s.ow, s.oh, s.cin, false, tile) } else { overrides().to_vec() };
    specialised.push(ov::ACT.set(act as usize));
    if tiled {
        specialised.push(ov::WIN_SHIFT.set(window_shift(s.w, s.cfg.padding)));
    }
    x.gpu().dispatch(
        &spec,
        &specialised,
        &p,
        &[x.binding(), w.binding(), b, y.binding()],
        grid(groups_for(threads, WG)),
    )?;
    Ok(y)
}

/// `forward_tiled`'s specialisation to a layer: kernel size, stride, rotation and the
/// divisors of its thread decoding (tiles per output row, output rows, channels).
fn tiled_overrides(
    k: usize,
    stride: usize,
    ow: usize,
    oh: usize,
    channels: usize,
    flip: bool,
    tile: usize,
) -> Vec<crate::gpu::OverrideValue> {
    vec![
        ov::FWD_TILE.set(tile),
        ov::WG.set(WG),
        ov::KSIZE.set(k),
        ov::STRIDE.set(stride),
        ov::FLIP.set(flip),
        ov::TILES_PER_ROW.set(ow.div_ceil(tile)),
        ov::OUT_H.set(oh),
        ov::CHANNELS.set(channels),
    ]
}

/// dx (gather), into a new tensor or added into `into`.
pub fn backward_input(g: &Tensor, w: &Tensor, s: &ConvShape, into: Option<&Tensor>) -> Result<Option<Tensor>> {
    let (dx, fresh) = crate::ops::grad_out(g.gpu(), into, [s.n, s.cin, s.h, s.w])?;
    if s.cfg.stride == 1 && s.cfg.padding < s.k && window_fits(TILE, 1, s.k) {
        // dx = correlation of dy (oh × ow) with the rotated kernel, padding k − 1 − pad,
        // giving h × w: forward_tiled's register window instead of the gather.
        let mut p = params(s, false, into.is_some());
        (p.h, p.w, p.oh, p.ow) = (s.oh as u32, s.ow as u32, s.h as u32, s.w as u32);
        p.pad = (s.k - 1 - s.cfg.padding) as u32;
        // Tiles fitted to the row through texel mirrors (as the forward's default), else 4.
        let texels = g.gpu().texels();
        let tile = if texels { row_fitted_tile(s.w, 1, s.k) } else { TILE };
        let threads = s.n * s.cin * s.h * s.w.div_ceil(tile);
        let mut specialised = tiled_overrides(s.k, 1, s.w, s.h, s.cin, true, tile);
        specialised.push(ov::WIN_SHIFT.set(window_shift(s.ow, p.pad as usize)));
        g.gpu().dispatch(
            &tiled_spec(g, w, texels),
            &specialised,
            &p,
            &[g.binding(), w.binding(), w.binding(), dx.binding()],
            grid(groups_for(threads, WG)),
        )?;
        return Ok(fresh);
    }
    let p = params(s, false, into.is_some());
    let mut overrides = vec![
        ov::WG.set(WG),
        ov::STRIDE.set(s.cfg.stride),
        ov::KSIZE.set(s.k),
        ov::IN_W.set(s.w),
        ov::IN_H.set(s.h),
        ov::CHANNELS.set(s.cin),
    ];
    let gpu = g.gpu();
    // Four columns per thread from dy's texels where the stride divides 4 (see the shader).
    if gpu.texels()
        && 4 % s.cfg.stride == 0
        && s.cfg.padding < s.k
        && s.k <= 7
        && gpu.texels_fit(&g.binding())
        && gpu.texels_fit(&w.binding())
    {
        overrides.push(ov::PAD.set(s.cfg.padding));
        let threads = s.n * s.cin * s.h * s.w.div_ceil(4);
        let bindings = [g.binding(), w.binding(), dx.binding()];
        gpu.dispatch(&BACKWARD_INPUT_TEXELS, &overrides, &p, &bindings, grid(groups_for(threads, WG)))?;
        return Ok(fresh);
    }
    let threads = s.n * s.cin * s.h * s.w;
    gpu.dispatch(
        &BACKWARD_INPUT,
        &overrides,
        &p,
        &[g.binding(), w.binding(), dx.binding()],
        grid(groups_for(threads, WG)),
    )?;
    Ok(fresh)
}

/// dw (one workgroup per channel), into a new tensor or added into `into`.
pub fn backward_weight(g: &Tensor, x: &Tensor, s: &ConvShape, into: Option<&Tensor>) -> Result<Option<Tensor>> {
    tap_weight_gradient(g, x, s, into, TapPairs::Depthwise { wide: true, narrow: true })
}

#[doc(hidden)]
/// [`backward_weight`] with items of at most 8 outputs (`wide` false): the twin the items of
/// 16 are measured against; `narrow` false: every channel on WG threads, the twin of the
/// narrow workgroups small channels get ([`NARROW_ITEMS`]).
pub fn backward_weight_with(
    g: &Tensor,
    x: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
    (wide, narrow): (bool, bool),
) -> Result<Option<Tensor>> {
    tap_weight_gradient(g, x, s, into, TapPairs::Depthwise { wide, narrow })
}

/// Below this many items (W_TILE outputs of one row) a channel, the depthwise weight gradient
/// runs on NARROW_WG threads a channel instead of WG: at the late stages' 6×11 and 3×6 planes
/// 64 threads hold one or two items each and pay six barrier rounds over every tap for them.
pub const NARROW_ITEMS: usize = 512;
const NARROW_WG: usize = 8;

/// Whether [`backward_weight`]'s tiles hold a `k`×`k` kernel at `stride`.
pub fn weight_gradient_fits(k: usize, stride: usize) -> bool {
    k * k <= MAX_TAPS && (TILE - 1) * stride + k <= MAX_WINDOW
}

/// Outputs per item of the weight gradient: 16 (`wide`) or 8 where the window fits the
/// shader's arrays and rows are long enough to fill such items (an accumulator written once
/// per 16 or 8 products); else 4 (on short rows, such as 15 columns, fewer items leave the
/// workgroup's fixed-order tree a larger share: measured slower).
fn weight_gradient_tile(k: usize, stride: usize, ow: usize, wide: bool) -> usize {
    let fits = |tile: usize| (tile - 1) * stride + k <= MAX_FWD_WINDOW;
    if wide && fits(WIDEST_W_TILE) && ow >= WIDEST_W_TILE_FROM {
        WIDEST_W_TILE
    } else if fits(WIDE_W_TILE) && ow >= 24 {
        WIDE_W_TILE
    } else {
        TILE
    }
}

/// A dense convolution's weight gradient on the same tiles: each (co, ci) pair of its
/// [cout, cin, k, k] weight is the correlation of dy's channel co with x's channel ci, which
/// is what a depthwise weight gradient computes per channel (`conv_dense::backward_weight`
/// calls it for kernels that fit). `channel_groups`: [`DENSE_CO_TILE`] output channels per
/// workgroup, each x window fetched once for all of them, where the device reads through
/// texel mirrors and cout is a multiple of it (the same bits as one pair per workgroup, to
/// which it falls back otherwise).
pub fn dense_weight_gradient(
    g: &Tensor,
    x: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
    channel_groups: bool,
) -> Result<Option<Tensor>> {
    let grouped = channel_groups && s.cout.is_multiple_of(DENSE_CO_TILE) && reads_texels(g, x);
    tap_weight_gradient(g, x, s, into, if grouped { TapPairs::ChannelGroups } else { TapPairs::Dense })
}

/// Which channels a weight-gradient workgroup correlates.
#[derive(Clone, Copy, PartialEq)]
enum TapPairs {
    /// Channel c of dy with channel c of x; `wide`: items of 16 outputs where they fit;
    /// `narrow`: NARROW_WG threads a channel below NARROW_ITEMS items.
    Depthwise { wide: bool, narrow: bool },
    /// One (co, ci) pair.
    Dense,
    /// x's channel ci with DENSE_CO_TILE channels of dy (texel mirrors only).
    ChannelGroups,
}

fn reads_texels(g: &Tensor, x: &Tensor) -> bool {
    let gpu = g.gpu();
    gpu.texels() && gpu.texels_fit(&g.binding()) && gpu.texels_fit(&x.binding())
}

/// dw for depthwise or dense convolutions, one workgroup per `pairs`.
fn tap_weight_gradient(
    g: &Tensor,
    x: &Tensor,
    s: &ConvShape,
    into: Option<&Tensor>,
    pairs: TapPairs,
) -> Result<Option<Tensor>> {
    if !weight_gradient_fits(s.k, s.cfg.stride) {
        return Err(crate::Error::InvalidArgument(format!(
            "depthwise weight gradient supports kernels up to 5×5 and windows of {MAX_WINDOW} inputs, got {}×{} at stride {}",
            s.k, s.k, s.cfg.stride
        )));
    }
    let (dims, workgroups) = match pairs {
        TapPairs::Depthwise { .. } => ([s.cin, 1, s.k, s.k], s.cin),
        TapPairs::Dense => ([s.cout, s.cin, s.k, s.k], s.cout * s.cin),
        TapPairs::ChannelGroups => ([s.cout, s.cin, s.k, s.k], s.cout / DENSE_CO_TILE * s.cin),
    };
    let (dw, fresh) = crate::ops::grad_out(g.gpu(), into, dims)?;
    let mut p = params(s, false, into.is_some());
    p.c = workgroups as u32;
    let spec = match pairs {
        TapPairs::ChannelGroups => &DENSE_WEIGHT_TEXELS,
        _ if reads_texels(g, x) => &BACKWARD_WEIGHT_TEXELS,
        _ => &BACKWARD_WEIGHT,
    };
    let (wide, narrow) = match pairs {
        TapPairs::Depthwise { wide, narrow } => (wide, narrow),
        _ => (false, false),
    };
    let w_tile = weight_gradient_tile(s.k, s.cfg.stride, s.ow, wide);
    let items = s.n * s.oh * s.ow.div_ceil(w_tile);
    let wg = if narrow && items < NARROW_ITEMS { NARROW_WG } else { WG };
    g.gpu().dispatch(
        spec,
        &[
            ov::WG.set(wg),
            ov::STRIDE.set(s.cfg.stride),
            ov::KSIZE.set(s.k),
            ov::OUT_H.set(s.oh),
            ov::DENSE_CIN.set(if let TapPairs::Depthwise { .. } = pairs { 0 } else { s.cin }),
            ov::W_TILE.set(w_tile),
            ov::CO_TILE.set(DENSE_CO_TILE),
        ],
        &p,
        &[g.binding(), x.binding(), dw.binding()],
        grid(workgroups as u32),
    )?;
    Ok(fresh)
}
