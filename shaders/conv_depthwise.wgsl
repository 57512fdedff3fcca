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
// Outputs per thread in forward_tiled (4, 8 or 16): 8 and 16 load each kernel row's window
// once for that many outputs. The window holds (FWD_TILE − 1)·stride + k ≤ MAX_FWD_WINDOW
// inputs (launcher-checked; the constant is in shaders/lib/texel_window.wgsl).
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
        if (FWD_TILE == 16u) {
            (*acc).q2 += wv * win4(win, 2u, kx);
            (*acc).q3 += wv * win4(win, 3u, kx);
        }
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
    if (FWD_TILE == 16u) {
        store_tile4(y0 + 8u, at.ox0 + 8u, acc.q2);
        store_tile4(y0 + 12u, at.ox0 + 12u, acc.q3);
    }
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

// dx[n, c, iy, ix] = Σ_{ky,kx} dy[n, c, oy, ox] · w[c, ky, kx] over oy·s − pad + ky = iy (same for x).
// One thread per input element, packed over (plane, row, column) so small planes fill the
// SIMD lanes (a grid with one row per workgroup left 5 of 6 lanes idle on an 11-pixel row).
// The stride, kernel size and the divisors of the decoding (IN_W, IN_H, CHANNELS) are
// override constants: integer division by a uniform value is scalarised on CPU SIMD, by a
// constant it becomes a multiply and shift.
override STRIDE: u32 = 1u;
override KSIZE: u32 = 3u;
override IN_W: u32 = 1u;
override IN_H: u32 = 1u;

@compute @workgroup_size(WG)
fn backward_input(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    let row_index = e / IN_W;      // (n·C + c)·H + iy
    let nc = row_index / IN_H;
    if (nc >= p.n * CHANNELS) { return; }
    let ix = e - row_index * IN_W;
    let iy = row_index - nc * IN_H;
    let c = nc % CHANNELS;
    let g0 = nc * p.oh * p.ow;
    var acc = 0.0;
    let ny = iy + p.pad;
    let nx = ix + p.pad;
    // Only taps with ky ≡ ny (mod STRIDE) reach an output row: start there, step by STRIDE.
    for (var ky = ny % STRIDE; ky < KSIZE && ky <= ny; ky += STRIDE) {
        let oy = (ny - ky) / STRIDE;
        if (oy >= p.oh) { continue; }
        let row = g0 + oy * p.ow;
        let w0 = (c * KSIZE + ky) * KSIZE;
        for (var kx = nx % STRIDE; kx < KSIZE && kx <= nx; kx += STRIDE) {
            let ox = (nx - kx) / STRIDE;
            if (ox >= p.ow) { continue; }
            acc += g[row + ox] * wt[w0 + kx];
        }
    }
    if (p.accumulate != 0u) { grad_out[e] = grad_out[e] + acc; } else { grad_out[e] = acc; }
}

// backward_input_texels: the gather for a stride dividing 4 (the stride-2 layers), 4
// consecutive input columns per thread with dy read through a texel mirror. ix0 is a
// multiple of 4, so for each kernel row the outputs that reach ix0 .. ix0 + 3 are one run of
// dy's row, ox0 = ix0 / STRIDE + ox_lead() .. + gather_span(), loaded once from aligned
// texels; with the padding PAD constant, which tap of which output reaches which column is
// constant too (the window index below).
override PAD: u32 = 0u;

// ⌈(PAD − k + 1) / STRIDE⌉ for PAD ≤ k − 1: the first contributing output, relative to ix0 / STRIDE.
fn ox_lead() -> i32 {
    return -i32((KSIZE - 1u - PAD) / STRIDE);
}

fn gather_span() -> u32 {
    return u32(i32((3u + PAD) / STRIDE) - ox_lead() + 1);
}

@compute @workgroup_size(WG)
fn backward_input_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                         @builtin(local_invocation_index) lid: u32) {
    let tiles = (IN_W + 3u) / 4u;
    let t = linear_index(wid, nwg, lid);
    let row_index = t / tiles;      // (n·C + c)·H + iy
    let nc = row_index / IN_H;
    if (nc >= p.n * CHANNELS) { return; }
    let ix0 = (t - row_index * tiles) * 4u;
    let iy = row_index - nc * IN_H;
    let c = nc % CHANNELS;
    let g0 = nc * p.oh * p.ow;
    let first = i32(ix0 / STRIDE) + ox_lead();
    var acc = vec4<f32>(0.0);
    // The channel's taps once, from the weight mirror (see texel_taps).
    var taps: array<f32, MAX_FWD_TAPS>;
    texel_taps(c, &taps);
    for (var ky = 0u; ky < KSIZE; ky++) {
        let ny = i32(iy + PAD) - i32(ky);
        if (ny < 0 || ny % i32(STRIDE) != 0 || ny / i32(STRIDE) >= i32(p.oh)) { continue; }
        var win: array<f32, MAX_FWD_WINDOW>;
        texel_window(x_texels, i32(g0 + u32(ny) / STRIDE * p.ow) + first, gather_span(), first, p.ow, &win);
        for (var j = 0u; j < 4u; j++) {
            for (var kx = 0u; kx < KSIZE; kx++) {
                // Column ix0 + j takes tap kx of output (ix0 + j + PAD − kx) / STRIDE when that divides.
                let num = j + PAD + STRIDE * KSIZE - kx; // ≡ ix0 + j + PAD − kx (mod STRIDE), ≥ 0
                if (num % STRIDE == 0u) {
                    acc[j] += win[i32(num / STRIDE) - i32(KSIZE) - ox_lead()] * taps[ky * KSIZE + kx];
                }
            }
        }
    }
    let e = row_index * IN_W + ix0;
    for (var j = 0u; j < 4u; j++) {
        if (ix0 + j < IN_W) {
            if (p.accumulate != 0u) { grad_out[e + j] = grad_out[e + j] + acc[j]; } else { grad_out[e + j] = acc[j]; }
        }
    }
}

// dw[c, ky, kx] = Σ_{n, oy, ox} dy[n, c, oy, ox] · x[n, c, oy·s − pad + ky, ox·s − pad + kx].
// One workgroup per channel. Each thread takes items of W_TILE consecutive outputs of one row
// (as forward_tiled): per kernel row it loads the input window once into registers and
// reuses it for the W_TILE outputs, so T outputs cost T + k·((T − 1)·s + k) loads instead
// of T·(1 + k²). The kernel size and stride are the override constants KSIZE and STRIDE, so
// the tap loops have constant bounds and the accumulators stay in registers. Items are
// stepped by WG with the quotient and remainder computed once, and the image of an item's
// row found by dividing by the constant OUT_H. p.c counts the workgroups' channels (pairs).
override DENSE_CIN: u32 = 0u;

// Which channel of dy and of x workgroup c correlates, and their channel counts.
struct WChannels {
    gc: u32,
    xc: u32,
    g_channels: u32,
    x_channels: u32,
}

fn w_channels(c: u32) -> WChannels {
    let dense = DENSE_CIN > 0u;
    let cin = max(DENSE_CIN, 1u);
    return WChannels(select(c, c / cin, dense), select(c, c % cin, dense), select(p.c, p.c / cin, dense),
                     select(p.c, cin, dense));
}

// A thread's walk over the items (row r = n·OH + oy, tile): from item lid, stepping by WG.
struct WItems {
    tile: u32,
    r: u32,
    tiles: u32,
    step_tiles: u32,
    step_rows: u32,
}

fn w_items(lid: u32) -> WItems {
    let tiles = (p.ow + W_TILE - 1u) / W_TILE;
    return WItems(lid % tiles, lid / tiles, tiles, WG % tiles, WG / tiles);
}

fn w_next(it: ptr<function, WItems>) {
    (*it).tile += (*it).step_tiles;
    (*it).r += (*it).step_rows;
    if ((*it).tile >= (*it).tiles) {
        (*it).tile -= (*it).tiles;
        (*it).r += 1u;
    }
}

// Where an item lies: its output row oy and first column ox0, dy's row start, x's plane
// start and the window's first input column.
struct WItemAt {
    oy: u32,
    ox0: u32,
    grow: u32,
    x0: u32,
    ix0: i32,
}

fn w_item_at(it: WItems, ch: WChannels) -> WItemAt {
    let n = it.r / OUT_H;
    let oy = it.r - n * OUT_H;
    let ox0 = it.tile * W_TILE;
    return WItemAt(oy, ox0, ((n * ch.g_channels + ch.gc) * p.oh + oy) * p.ow, (n * ch.x_channels + ch.xc) * p.h * p.w,
                   i32(ox0 * STRIDE) - i32(p.pad));
}

fn w_span() -> u32 {
    return (W_TILE - 1u) * STRIDE + KSIZE;
}

// One kernel row's taps: the item's output gradients (gw[0 .. W_TILE]) against the row's
// input window, four outputs per dot product. With 8 or 16 outputs an accumulator is
// written once per 8 or 16 products: lavapipe masks every write to a variable carried by
// the item loop (a load, a blend and a store).
fn w_row_taps(acc: ptr<function, array<f32, MAX_TAPS>>, ky: u32, gw: ptr<function, array<f32, MAX_FWD_WINDOW>>,
              win: ptr<function, array<f32, MAX_FWD_WINDOW>>) {
    for (var kx = 0u; kx < KSIZE; kx++) {
        var v = dot(w_quad(gw, 0u, 1u, 0u), w_quad(win, 0u, STRIDE, kx));
        for (var q = 1u; q < W_TILE / 4u; q++) { v += dot(w_quad(gw, q, 1u, 0u), w_quad(win, q, STRIDE, kx)); }
        (*acc)[ky * KSIZE + kx] += v;
    }
}

// Elements (4q + i)·step + offset, i = 0 .. 3, of a window.
fn w_quad(a: ptr<function, array<f32, MAX_FWD_WINDOW>>, q: u32, step: u32, offset: u32) -> vec4<f32> {
    let s = 4u * q * step + offset;
    return vec4<f32>((*a)[s], (*a)[s + step], (*a)[s + 2u * step], (*a)[s + 3u * step]);
}

// Sums the threads' taps in a fixed-order tree and writes (or adds) channel c's gradient.
fn w_reduce_store(c: u32, lid: u32, acc: ptr<function, array<f32, MAX_TAPS>>) {
    let taps = KSIZE * KSIZE;
    for (var t = 0u; t < taps; t++) { partial[t * WG + lid] = (*acc)[t]; }
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride = stride / 2u) {
        if (lid < stride) {
            for (var t = 0u; t < taps; t++) {
                partial[t * WG + lid] = partial[t * WG + lid] + partial[t * WG + lid + stride];
            }
        }
        workgroupBarrier();
    }
    if (lid < taps) {
        let o = c * taps + lid;
        let v = partial[lid * WG];
        if (p.accumulate != 0u) { grad_out[o] = grad_out[o] + v; } else { grad_out[o] = v; }
    }
}

@compute @workgroup_size(WG)
fn backward_weight(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) lid: u32) {
    let c = wid.y * nwg.x + wid.x;
    // c is uniform across the workgroup, so returning here keeps the barriers uniform.
    if (c >= p.c) { return; }
    let ch = w_channels(c);
    var acc: array<f32, MAX_TAPS>; // zero-initialised
    var it = w_items(lid);
    loop {
        if (it.r >= p.n * p.oh) { break; }
        let at = w_item_at(it, ch);
        var gw: array<f32, MAX_FWD_WINDOW>; // zero past the row's end
        for (var j = 0u; j < W_TILE; j++) {
            if (at.ox0 + j < p.ow) { gw[j] = g[at.grow + at.ox0 + j]; }
        }
        for (var ky = 0u; ky < KSIZE; ky++) {
            let iy = i32(at.oy * STRIDE + ky) - i32(p.pad);
            if (iy < 0 || iy >= i32(p.h)) { continue; }
            let xrow = at.x0 + u32(iy) * p.w;
            var win: array<f32, MAX_FWD_WINDOW>;
            for (var j = 0u; j < w_span(); j++) {
                let ix = at.ix0 + i32(j);
                let inside = ix >= 0 && ix < i32(p.w);
                win[j] = select(0.0, x_for_w[xrow + u32(clamp(ix, 0, i32(p.w) - 1))], inside);
            }
            w_row_taps(&acc, ky, &gw, &win);
        }
        w_next(&it);
    }
    w_reduce_store(c, lid, &acc);
}

// backward_weight with dy and x read through texel mirrors: an item's 4 output gradients
// and each row's input window from aligned texels (texel_window).
@group(0) @binding(2) var x2_texels: texture_storage_2d<rgba32float, read>;

@compute @workgroup_size(WG)
fn backward_weight_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                          @builtin(local_invocation_index) lid: u32) {
    let c = wid.y * nwg.x + wid.x;
    if (c >= p.c) { return; }
    let ch = w_channels(c);
    var acc: array<f32, MAX_TAPS>; // zero-initialised
    var it = w_items(lid);
    loop {
        if (it.r >= p.n * p.oh) { break; }
        let at = w_item_at(it, ch);
        var gw: array<f32, MAX_FWD_WINDOW>;
        texel_window(x_texels, i32(at.grow + at.ox0), W_TILE, i32(at.ox0), p.ow, &gw);
        for (var ky = 0u; ky < KSIZE; ky++) {
            let iy = i32(at.oy * STRIDE + ky) - i32(p.pad);
            if (iy < 0 || iy >= i32(p.h)) { continue; }
            var win: array<f32, MAX_FWD_WINDOW>;
            texel_window(x2_texels, i32(at.x0 + u32(iy) * p.w) + at.ix0, w_span(), at.ix0, p.w, &win);
            w_row_taps(&acc, ky, &gw, &win);
        }
        w_next(&it);
    }
    w_reduce_store(c, lid, &acc);
}

// The dense weight gradient with CO_TILE (≤ MAX_CO_TILE) output channels per workgroup, dy
// and x through texel mirrors: workgroup c correlates x's channel ci = c % DENSE_CIN with
// dy's channels co0 .. co0 + CO_TILE (co0 = c / DENSE_CIN · CO_TILE), so each row window of
// x, fetched once, serves CO_TILE pairs where backward_weight_texels fetches it once per
// pair (16 times for the stem). A thread's items, sums and tree are those of the per-pair
// kernel, so each pair's gradient is the same bits. p.c counts the workgroups.
override CO_TILE: u32 = 4u;
const MAX_CO_TILE: u32 = 4u;

// w_row_taps for member t of the group: its output gradients lo (and hi where W_TILE = 8)
// against the row's input window, into taps t·KSIZE² .. of acc.
fn group_row_taps(acc: ptr<function, array<f32, 100>>, t: u32, ky: u32, lo: vec4<f32>, hi: vec4<f32>,
                  win: ptr<function, array<f32, MAX_FWD_WINDOW>>) {
    for (var kx = 0u; kx < KSIZE; kx++) {
        let xs = vec4<f32>((*win)[kx], (*win)[STRIDE + kx], (*win)[2u * STRIDE + kx], (*win)[3u * STRIDE + kx]);
        var v = dot(lo, xs);
        if (W_TILE == 8u) {
            let s4 = 4u * STRIDE + kx;
            v += dot(hi, vec4<f32>((*win)[s4], (*win)[s4 + STRIDE], (*win)[s4 + 2u * STRIDE], (*win)[s4 + 3u * STRIDE]));
        }
        (*acc)[(t * KSIZE + ky) * KSIZE + kx] += v;
    }
}

@compute @workgroup_size(WG)
fn dense_weight_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                       @builtin(local_invocation_index) lid: u32) {
    let c = wid.y * nwg.x + wid.x;
    if (c >= p.c) { return; } // uniform across the workgroup: the barriers stay uniform
    let ci = c % DENSE_CIN;
    let co0 = c / DENSE_CIN * CO_TILE;
    let ch = WChannels(co0, ci, p.c / DENSE_CIN * CO_TILE, DENSE_CIN);
    let plane = p.oh * p.ow;
    var acc: array<f32, 100>; // MAX_CO_TILE × MAX_TAPS, zero-initialised
    var it = w_items(lid);
    loop {
        if (it.r >= p.n * p.oh) { break; }
        let at = w_item_at(it, ch);
        var lo: array<vec4<f32>, MAX_CO_TILE>;
        var hi: array<vec4<f32>, MAX_CO_TILE>;
        for (var t = 0u; t < CO_TILE; t++) {
            var gw: array<f32, MAX_FWD_WINDOW>;
            texel_window(x_texels, i32(at.grow + t * plane + at.ox0), W_TILE, i32(at.ox0), p.ow, &gw);
            lo[t] = vec4<f32>(gw[0], gw[1], gw[2], gw[3]);
            hi[t] = vec4<f32>(gw[4], gw[5], gw[6], gw[7]);
        }
        for (var ky = 0u; ky < KSIZE; ky++) {
            let iy = i32(at.oy * STRIDE + ky) - i32(p.pad);
            if (iy < 0 || iy >= i32(p.h)) { continue; }
            var win: array<f32, MAX_FWD_WINDOW>;
            texel_window(x2_texels, i32(at.x0 + u32(iy) * p.w) + at.ix0, w_span(), at.ix0, p.w, &win);
            for (var t = 0u; t < CO_TILE; t++) { group_row_taps(&acc, t, ky, lo[t], hi[t], &win); }
        }
        w_next(&it);
    }
    for (var t = 0u; t < CO_TILE; t++) {
        var taps: array<f32, MAX_TAPS>;
        for (var i = 0u; i < KSIZE * KSIZE; i++) { taps[i] = acc[t * KSIZE * KSIZE + i]; }
        w_reduce_store((co0 + t) * DENSE_CIN + ci, lid, &taps);
        workgroupBarrier(); // the next member's tree reuses `partial`
    }
}
