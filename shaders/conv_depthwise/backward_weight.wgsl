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
    // A workgroup narrower than the taps (8 threads, 9 or 25 taps) stores several each.
    for (var t = lid; t < taps; t += WG) {
        let o = c * taps + t;
        let v = partial[t * WG];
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
