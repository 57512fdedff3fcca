// Depthwise 2-D convolution (torch.nn.Conv2d with groups = in_channels = out_channels,
// weight [C, 1, k, k]), NCHW f32, any kernel size, stride and zero padding; output size
// floor((in + 2·pad − k) / stride) + 1 as PyTorch.
//
// Entry points:
//   forward          one thread per output element, direct loads: the baseline.
//   forward_tiled    one thread per 4 consecutive outputs of a row: each input row window
//                    (3·stride + k values) is loaded once into registers and reused by the 4
//                    outputs, and the k·k weights once for all 4; specialised per layer shape.
//   backward_input   dx as a gather over the outputs that read each input (no atomics);
//                    stride and kernel size specialised as override constants. At stride 1
//                    dx is the correlation of dy with the kernel rotated by 180° and
//                    padding k − 1 − pad, which forward_tiled computes (FLIP) faster.
//   backward_weight  dw: one workgroup per channel; each thread sums the k·k products over a
//                    strided share of the output rows' 4-wide tiles (input windows reused
//                    from registers), then a fixed-order tree in workgroup memory combines
//                    the threads (deterministic). With DENSE_CIN > 0 it is a dense
//                    convolution's weight gradient instead (the stem's): workgroup c is the
//                    pair (co, ci) = (c / DENSE_CIN, c % DENSE_CIN), reading dy's channel co
//                    and x's channel ci; the same correlation, so the same tiles.
// Bindings: forward:          0 = Params, 1 = x, 2 = w, 3 = bias (any buffer if has_bias = 0), 4 = y
//           backward_input:   0 = Params, 1 = g (dy), 2 = w, 3 = dx
//           backward_weight:  0 = Params, 1 = g (dy), 2 = x, 3 = dw
// With accumulate = 1 the backward kernels add into dx / dw instead of overwriting them.

struct Params {
    n: u32,
    c: u32,
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    k: u32,
    stride: u32,
    pad: u32,
    has_bias: u32,
    accumulate: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
    _pad4: u32,
}

override WG: u32 = 64u;

// ACT and act(): lib/activation.wgsl.

const MAX_TAPS: u32 = 25u;   // kernels up to 5×5 in backward_weight
// Outputs per item of backward_weight: 4, 8 or 16, its window (W_TILE − 1)·stride + k ≤
// MAX_FWD_WINDOW inputs (launcher-checked).
override W_TILE: u32 = 4u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> wt: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
// backward views
@group(0) @binding(1) var<storage, read> g: array<f32>;
@group(0) @binding(2) var<storage, read> x_for_w: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_out: array<f32>;

var<workgroup> partial: array<f32, 1600>; // WG (≤ 64) × MAX_TAPS

@compute @workgroup_size(WG)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.n * p.c * p.oh * p.ow) { return; }
    let ox = e % p.ow;
    let oy = (e / p.ow) % p.oh;
    let nc = e / (p.ow * p.oh);
    let c = nc % p.c;
    var acc = 0.0;
    if (p.has_bias != 0u) { acc = bias[c]; }
    let x0 = nc * p.h * p.w;
    for (var ky = 0u; ky < p.k; ky++) {
        let iy = i32(oy * p.stride + ky) - i32(p.pad);
        if (iy < 0 || iy >= i32(p.h)) { continue; }
        for (var kx = 0u; kx < p.k; kx++) {
            let ix = i32(ox * p.stride + kx) - i32(p.pad);
            if (ix < 0 || ix >= i32(p.w)) { continue; }
            acc += x[x0 + u32(iy) * p.w + u32(ix)] * wt[(c * p.k + ky) * p.k + kx];
        }
    }
    y[e] = act(acc);
}

// forward_tiled is specialised per layer shape: kernel size and stride (KSIZE, STRIDE: the
// window and tap loops have constant bounds, so the window stays in registers), the kernel
// rotation FLIP, and the divisors that decode a thread's coordinates (TILES_PER_ROW, OUT_H,
// CHANNELS: integer division by a uniform value is scalarised on CPU SIMD, by a constant it
// is a multiply and shift).
override FLIP: bool = false;
override TILES_PER_ROW: u32 = 1u;
override OUT_H: u32 = 1u;
override CHANNELS: u32 = 1u;
// Outputs per thread in forward_tiled (4, 8, 12 or 16): the wider load each kernel row's
// window once for that many outputs; 12 fits an 11-pixel row in one tile. The window holds
// (FWD_TILE − 1)·stride + k ≤ MAX_FWD_WINDOW inputs (launcher-checked; the constant is in
// shaders/lib/texel_window.wgsl).
override FWD_TILE: u32 = 4u;
const MAX_FWD_TAPS: u32 = 49u; // kernels up to 7×7 (launcher-checked)

// Stores 4 outputs of forward_tiled from y index y0 (column ox0), those inside the row.
fn store_tile4(y0: u32, ox0: u32, acc: vec4<f32>) {
    let r = vec4<f32>(act(acc.x), act(acc.y), act(acc.z), act(acc.w));
    for (var j = 0u; j < 4u; j++) {
        if (ox0 + j < p.ow) {
            if (p.accumulate != 0u) { y[y0 + j] = y[y0 + j] + acc[j]; } else { y[y0 + j] = r[j]; }
        }
    }
}

// Where one forward_tiled thread works: output row (n·C + c)·OH + oy, its first column,
// and the channel.
struct TileAt {
    valid: bool,
    row_index: u32,
    nc: u32,
    c: u32,
    oy: u32,
    ox0: u32,
}

fn tile_at(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> TileAt {
    var at: TileAt;
    let t = linear_index(wid, nwg, lid);
    at.row_index = t / TILES_PER_ROW;     // (n·C + c)·OH + oy
    at.nc = at.row_index / OUT_H;
    at.valid = at.nc < p.n * CHANNELS;
    at.ox0 = (t - at.row_index * TILES_PER_ROW) * FWD_TILE;
    at.oy = at.row_index - at.nc * OUT_H;
    at.c = at.nc % CHANNELS;
    return at;
}

// Inputs of a window: (FWD_TILE − 1)·stride + k.
fn fwd_span() -> u32 {
    return (FWD_TILE - 1u) * STRIDE + KSIZE;
}

// Channel c's k² taps from the weight buffer.
fn buffer_taps(c: u32, taps: ptr<function, array<f32, MAX_FWD_TAPS>>) {
    for (var t = 0u; t < KSIZE * KSIZE; t++) { (*taps)[t] = wt[c * KSIZE * KSIZE + t]; }
}

// A forward_tiled thread's sums: outputs ox0 + 4i .. ox0 + 4i + 3 in q[i] (named fields, which
// lavapipe keeps in registers), those past FWD_TILE unused.
struct FwdAcc {
    q0: vec4<f32>,
    q1: vec4<f32>,
    q2: vec4<f32>,
    q3: vec4<f32>,
}

// Outputs 4i .. 4i + 3's inputs of window column kx.
fn win4(win: ptr<function, array<f32, MAX_FWD_WINDOW>>, i: u32, kx: u32) -> vec4<f32> {
    let j = 4u * i * STRIDE + kx;
    return vec4<f32>((*win)[j], (*win)[j + STRIDE], (*win)[j + 2u * STRIDE], (*win)[j + 3u * STRIDE]);
}

// One kernel row's taps on its input window. FLIP rotates the kernel by 180°: tap (ky, kx) is
// then k² − 1 − (ky·k + kx).
fn row_taps(taps: ptr<function, array<f32, MAX_FWD_TAPS>>, ky: u32, win: ptr<function, array<f32, MAX_FWD_WINDOW>>,
            acc: ptr<function, FwdAcc>) {
    for (var kx = 0u; kx < KSIZE; kx++) {
        var tap = ky * KSIZE + kx;
        if (FLIP) { tap = KSIZE * KSIZE - 1u - tap; }
        let wv = (*taps)[tap];
        (*acc).q0 += wv * win4(win, 0u, kx);
        if (FWD_TILE >= 8u) { (*acc).q1 += wv * win4(win, 1u, kx); }
        if (FWD_TILE >= 12u) { (*acc).q2 += wv * win4(win, 2u, kx); }
        if (FWD_TILE == 16u) { (*acc).q3 += wv * win4(win, 3u, kx); }
    }
}

fn tile_start(at: TileAt) -> FwdAcc {
    var b = vec4<f32>(0.0);
    if (p.has_bias != 0u) { b = vec4<f32>(bias[at.c]); }
    return FwdAcc(b, b, b, b);
}

fn tile_store(at: TileAt, acc: FwdAcc) {
    let y0 = at.row_index * p.ow + at.ox0;
    store_tile4(y0, at.ox0, acc.q0);
    if (FWD_TILE >= 8u) { store_tile4(y0 + 4u, at.ox0 + 4u, acc.q1); }
    if (FWD_TILE >= 12u) { store_tile4(y0 + 8u, at.ox0 + 8u, acc.q2); }
    if (FWD_TILE == 16u) { store_tile4(y0 + 12u, at.ox0 + 12u, acc.q3); }
}

@compute @workgroup_size(WG)
fn forward_tiled(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) lid: u32) {
    let at = tile_at(wid, nwg, lid);
    if (!at.valid) { return; }
    var acc = tile_start(at);
    let x0 = at.nc * p.h * p.w;
    let ix0 = i32(at.ox0 * STRIDE) - i32(p.pad);
    var taps: array<f32, MAX_FWD_TAPS>;
    buffer_taps(at.c, &taps);
    for (var ky = 0u; ky < KSIZE; ky++) {
        let iy = i32(at.oy * STRIDE + ky) - i32(p.pad);
        if (iy < 0 || iy >= i32(p.h)) { continue; }
        let row = x0 + u32(iy) * p.w;
        // The input window of this row, zero outside the image.
        var win: array<f32, MAX_FWD_WINDOW>;
        for (var j = 0u; j < fwd_span(); j++) {
            let ix = ix0 + i32(j);
            let inside = ix >= 0 && ix < i32(p.w);
            win[j] = select(0.0, x[row + u32(clamp(ix, 0, i32(p.w) - 1))], inside);
        }
        row_taps(&taps, ky, &win, &acc);
    }
    tile_store(at, acc);
}

// forward_tiled with x and w read through texel mirrors (src/gpu/texels.rs): each row's
// window from aligned texels (texel_window) instead of fwd_span() scalar loads, the taps from
// ⌈k² / 4⌉ + 1 texels (texel_taps) instead of k² scalar loads.
@group(0) @binding(1) var x_texels: texture_storage_2d<rgba32float, read>;
@group(0) @binding(2) var w_texels: texture_storage_2d<rgba32float, read>;
// (texel, texel_window and shifted: shaders/lib/texel_window.wgsl, appended to this file.)

// Channel c's k² taps (elements c·k² ..) from the texels holding them, shifted by the
// misalignment of c·k². The texel after the last one needed only feeds unused lanes.
fn texel_taps(c: u32, taps: ptr<function, array<f32, MAX_FWD_TAPS>>) {
    let kk = KSIZE * KSIZE;
    let start = c * kk;
    let q = i32(start / 4u);
    let r = start % 4u;
    let n4 = (kk + 3u) / 4u; // ≤ 13 for kk ≤ 49
    var tx: array<vec4<f32>, 14>;
    for (var g = 0u; g <= n4; g++) { tx[g] = texel(w_texels, q + i32(g)); }
    for (var g = 0u; g < n4; g++) {
        let v = shifted(tx[g], tx[g + 1u], r);
        for (var i = 0u; i < 4u; i++) {
            if (4u * g + i < kk) { (*taps)[4u * g + i] = v[i]; }
        }
    }
}

@compute @workgroup_size(WG)
fn forward_tiled_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                        @builtin(local_invocation_index) lid: u32) {
    let at = tile_at(wid, nwg, lid);
    if (!at.valid) { return; }
    var acc = tile_start(at);
    let x0 = at.nc * p.h * p.w;
    let ix0 = i32(at.ox0 * STRIDE) - i32(p.pad);
    var taps: array<f32, MAX_FWD_TAPS>;
    texel_taps(at.c, &taps);
    for (var ky = 0u; ky < KSIZE; ky++) {
        let iy = i32(at.oy * STRIDE + ky) - i32(p.pad);
        if (iy < 0 || iy >= i32(p.h)) { continue; }
        let start = i32(x0 + u32(iy) * p.w) + ix0;
        var win: array<f32, MAX_FWD_WINDOW>;
        texel_window(x_texels, start, fwd_span(), ix0, p.w, &win);
        row_taps(&taps, ky, &win, &acc);
    }
    tile_store(at, acc);
}

