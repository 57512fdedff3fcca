// Dense 2-D convolution (torch.nn.Conv2d, groups = 1, weight [Cout, Cin, k, k]), NCHW f32,
// any kernel size, stride and zero padding; output size floor((in + 2·pad − k) / stride) + 1.
// In MobileNetV3 this is the stem (3 → 16, 3×3, stride 2); 1×1 convolutions go to the GEMM.
//
// Entry points:
//   forward          one thread per output element: the baseline.
//   forward_tiled    one thread per output position and 8 output channels: each input tap
//                    is loaded once and used for 8 channels (Cin·k·k loads for 8·Cin·k·k FMAs).
//   forward_rows     one thread per 4 consecutive outputs of a row and 8 output channels:
//                    per (input channel, kernel row) the input window is loaded once into
//                    registers for 4 outputs × 8 channels; kernel size and stride are override
//                    constants (KSIZE, STRIDE), so the tap loops have constant bounds.
//   forward_rows_texels  forward_rows reading x and the weights (K-major) through texel mirrors.
//   backward_input   dx as a gather over the outputs that read each input (no atomics).
//   transposed_forward  torch.nn.ConvTranspose2d: the same gather, plus a bias.
//   backward_weight  dw: one workgroup per (co, ci); each thread sums the k·k products over a
//                    strided share of the N·OH·OW positions, then a fixed-order tree.
// Bindings: forward:          0 = Params, 1 = x, 2 = w, 3 = bias (any buffer if has_bias = 0), 4 = y
//           forward_rows_texels: as forward, 1 = x's texels, 2 = the texels of wk [cin·k², cout]
//           backward_input:   0 = Params, 1 = dy, 2 = w, 3 = dx
//           transposed_forward: as forward (1 = x, 2 = w [Cin_t, Cout_t, k, k], 3 = bias, 4 = y)
//           backward_weight:  0 = Params, 1 = g (dy), 2 = x, 3 = dw

struct Params {
    n: u32,
    cin: u32,
    h: u32,
    w: u32,
    cout: u32,
    oh: u32,
    ow: u32,
    k: u32,
    stride: u32,
    pad: u32,
    has_bias: u32,
    accumulate: u32,
}

override WG: u32 = 64u;

// ACT and act(): lib/activation.wgsl.

const MAX_TAPS: u32 = 49u;  // kernels up to 7×7 in backward_weight
const CO_TILE: u32 = 8u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> wt: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@group(0) @binding(1) var<storage, read> g: array<f32>;
@group(0) @binding(2) var<storage, read> x_for_w: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_out: array<f32>;

var<workgroup> partial: array<f32, 3136>; // WG (≤ 64) × MAX_TAPS

fn w_index(co: u32, ci: u32, ky: u32, kx: u32) -> u32 {
    return ((co * p.cin + ci) * p.k + ky) * p.k + kx;
}

@compute @workgroup_size(WG)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.n * p.cout * p.oh * p.ow) { return; }
    let ox = e % p.ow;
    let oy = (e / p.ow) % p.oh;
    let co = (e / (p.ow * p.oh)) % p.cout;
    let n = e / (p.ow * p.oh * p.cout);
    var acc = 0.0;
    if (p.has_bias != 0u) { acc = bias[co]; }
    for (var ci = 0u; ci < p.cin; ci++) {
        let x0 = (n * p.cin + ci) * p.h * p.w;
        for (var ky = 0u; ky < p.k; ky++) {
            let iy = i32(oy * p.stride + ky) - i32(p.pad);
            if (iy < 0 || iy >= i32(p.h)) { continue; }
            for (var kx = 0u; kx < p.k; kx++) {
                let ix = i32(ox * p.stride + kx) - i32(p.pad);
                if (ix < 0 || ix >= i32(p.w)) { continue; }
                acc += x[x0 + u32(iy) * p.w + u32(ix)] * wt[w_index(co, ci, ky, kx)];
            }
        }
    }
    y[e] = act(acc);
}

@compute @workgroup_size(WG)
fn forward_tiled(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) lid: u32) {
    let groups = (p.cout + CO_TILE - 1u) / CO_TILE;
    let t = linear_index(wid, nwg, lid);
    if (t >= p.n * groups * p.oh * p.ow) { return; }
    let pos = t % (p.oh * p.ow);
    let ox = pos % p.ow;
    let oy = pos / p.ow;
    let co0 = ((t / (p.oh * p.ow)) % groups) * CO_TILE;
    let n = t / (p.oh * p.ow * groups);
    var lo = vec4<f32>(0.0);
    var hi = vec4<f32>(0.0);
    // Output channels past cout read channel cout − 1's weights; their sums are never stored.
    var cos: array<u32, 8>;
    for (var j = 0u; j < CO_TILE; j++) { cos[j] = min(co0 + j, p.cout - 1u); }
    for (var ci = 0u; ci < p.cin; ci++) {
        let x0 = (n * p.cin + ci) * p.h * p.w;
        for (var ky = 0u; ky < p.k; ky++) {
            let iy = i32(oy * p.stride + ky) - i32(p.pad);
            if (iy < 0 || iy >= i32(p.h)) { continue; }
            for (var kx = 0u; kx < p.k; kx++) {
                let ix = i32(ox * p.stride + kx) - i32(p.pad);
                if (ix < 0 || ix >= i32(p.w)) { continue; }
                let xv = x[x0 + u32(iy) * p.w + u32(ix)];
                lo += xv * vec4<f32>(wt[w_index(cos[0], ci, ky, kx)], wt[w_index(cos[1], ci, ky, kx)],
                                     wt[w_index(cos[2], ci, ky, kx)], wt[w_index(cos[3], ci, ky, kx)]);
                hi += xv * vec4<f32>(wt[w_index(cos[4], ci, ky, kx)], wt[w_index(cos[5], ci, ky, kx)],
                                     wt[w_index(cos[6], ci, ky, kx)], wt[w_index(cos[7], ci, ky, kx)]);
            }
        }
    }
    for (var j = 0u; j < CO_TILE; j++) {
        let co = co0 + j;
        if (co >= p.cout) { break; }
        var v = select(hi[j - 4u], lo[j], j < 4u);
        if (p.has_bias != 0u) { v += bias[co]; }
        y[((n * p.cout + co) * p.oh + oy) * p.ow + ox] = act(v);
    }
}

// Σ_co Σ_{ky,kx} x[n, co, oy, ox] · w[co, ci, ky, kx] over oy·s − pad + ky = iy (and ox
// likewise), binding 1 read as the [N, Cout, OH, OW] tensor: the gather of a convolution's
// input gradient, which is also the transposed convolution of binding 1.
fn gather_transposed(n: u32, ci: u32, iy: u32, ix: u32) -> f32 {
    var acc = 0.0;
    for (var ky = 0u; ky < p.k; ky++) {
        let ny = i32(iy + p.pad) - i32(ky);
        if (ny < 0 || ny % i32(p.stride) != 0) { continue; }
        let oy = u32(ny) / p.stride;
        if (oy >= p.oh) { continue; }
        for (var kx = 0u; kx < p.k; kx++) {
            let nx = i32(ix + p.pad) - i32(kx);
            if (nx < 0 || nx % i32(p.stride) != 0) { continue; }
            let ox = u32(nx) / p.stride;
            if (ox >= p.ow) { continue; }
            for (var co = 0u; co < p.cout; co++) {
                acc += x[((n * p.cout + co) * p.oh + oy) * p.ow + ox] * wt[w_index(co, ci, ky, kx)];
            }
        }
    }
    return acc;
}

// forward_rows's specialisation: kernel size and stride, and the divisors of its thread
// decoding (4-wide tiles per output row, output rows, groups of 8 output channels).
override KSIZE: u32 = 3u;
override STRIDE: u32 = 1u;
override TILES_PER_ROW: u32 = 1u;
override OUT_H: u32 = 1u;
override CO_GROUPS: u32 = 1u;
const MAX_ROW_WINDOW: u32 = 16u; // (4 − 1)·STRIDE + KSIZE, launcher-checked

// Stores output channel co's 4 outputs ox0 .. ox0 + 3 of row oy (those inside the image).
fn store_row4(n: u32, co: u32, oy: u32, ox0: u32, v: vec4<f32>) {
    if (co >= p.cout) { return; }
    var r = v;
    if (p.has_bias != 0u) { r += vec4<f32>(bias[co]); }
    let y0 = ((n * p.cout + co) * p.oh + oy) * p.ow + ox0;
    for (var j = 0u; j < 4u; j++) {
        if (ox0 + j < p.ow) { y[y0 + j] = act(r[j]); }
    }
}

// Where one forward_rows thread works: image n, its first output channel co0, output row oy
// and first column ox0.
struct RowsAt {
    valid: bool,
    n: u32,
    co0: u32,
    oy: u32,
    ox0: u32,
}

fn rows_at(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> RowsAt {
    var at: RowsAt;
    let t = linear_index(wid, nwg, lid);
    let row_index = t / TILES_PER_ROW; // (n·CO_GROUPS + group)·OH + oy
    let ng = row_index / OUT_H;
    at.valid = ng < p.n * CO_GROUPS;
    at.ox0 = (t - row_index * TILES_PER_ROW) * 4u;
    at.oy = row_index - ng * OUT_H;
    at.n = ng / CO_GROUPS;
    at.co0 = (ng - at.n * CO_GROUPS) * CO_TILE;
    return at;
}

// The 8 channels' 4 outputs each (channels from cout on are not stored).
fn store_rows8(at: RowsAt, a0: vec4<f32>, a1: vec4<f32>, a2: vec4<f32>, a3: vec4<f32>, a4: vec4<f32>,
               a5: vec4<f32>, a6: vec4<f32>, a7: vec4<f32>) {
    store_row4(at.n, at.co0 + 0u, at.oy, at.ox0, a0);
    store_row4(at.n, at.co0 + 1u, at.oy, at.ox0, a1);
    store_row4(at.n, at.co0 + 2u, at.oy, at.ox0, a2);
    store_row4(at.n, at.co0 + 3u, at.oy, at.ox0, a3);
    store_row4(at.n, at.co0 + 4u, at.oy, at.ox0, a4);
    store_row4(at.n, at.co0 + 5u, at.oy, at.ox0, a5);
    store_row4(at.n, at.co0 + 6u, at.oy, at.ox0, a6);
    store_row4(at.n, at.co0 + 7u, at.oy, at.ox0, a7);
}

@compute @workgroup_size(WG)
fn forward_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let at = rows_at(wid, nwg, lid);
    if (!at.valid) { return; }
    let n = at.n; let co0 = at.co0; let oy = at.oy; let ox0 = at.ox0;
    // Output channels past cout read channel cout − 1's weights; they are never stored
    // (co0 itself is always below cout).
    let last = p.cout - 1u;
    let co1 = min(co0 + 1u, last); let co2 = min(co0 + 2u, last); let co3 = min(co0 + 3u, last);
    let co4 = min(co0 + 4u, last); let co5 = min(co0 + 5u, last); let co6 = min(co0 + 6u, last); let co7 = min(co0 + 7u, last);
    var a0 = vec4<f32>(0.0); var a1 = vec4<f32>(0.0); var a2 = vec4<f32>(0.0); var a3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0); var a5 = vec4<f32>(0.0); var a6 = vec4<f32>(0.0); var a7 = vec4<f32>(0.0);
    let ix0 = i32(ox0 * STRIDE) - i32(p.pad);
    for (var ci = 0u; ci < p.cin; ci++) {
        let x0 = (n * p.cin + ci) * p.h * p.w;
        for (var ky = 0u; ky < KSIZE; ky++) {
            let iy = i32(oy * STRIDE + ky) - i32(p.pad);
            if (iy < 0 || iy >= i32(p.h)) { continue; }
            let row = x0 + u32(iy) * p.w;
            var win: array<f32, MAX_ROW_WINDOW>;
            for (var j = 0u; j < 3u * STRIDE + KSIZE; j++) {
                let ix = ix0 + i32(j);
                win[j] = select(0.0, x[row + u32(clamp(ix, 0, i32(p.w) - 1))], ix >= 0 && ix < i32(p.w));
            }
            for (var kx = 0u; kx < KSIZE; kx++) {
                let xs = vec4<f32>(win[kx], win[STRIDE + kx], win[2u * STRIDE + kx], win[3u * STRIDE + kx]);
                a0 += wt[w_index(co0, ci, ky, kx)] * xs;
                a1 += wt[w_index(co1, ci, ky, kx)] * xs;
                a2 += wt[w_index(co2, ci, ky, kx)] * xs;
                a3 += wt[w_index(co3, ci, ky, kx)] * xs;
                a4 += wt[w_index(co4, ci, ky, kx)] * xs;
                a5 += wt[w_index(co5, ci, ky, kx)] * xs;
                a6 += wt[w_index(co6, ci, ky, kx)] * xs;
                a7 += wt[w_index(co7, ci, ky, kx)] * xs;
            }
        }
    }
    store_rows8(at, a0, a1, a2, a3, a4, a5, a6, a7);
}

// forward_rows with x's row windows from aligned texels (texel_window) instead of 3·stride + k
// scalar loads each, and the weights K-major, wk [cin·k², cout] (cout a multiple of 4,
// launcher-checked), so a tap's 8 output channels are 2 texels instead of 8 scalar loads.
@group(0) @binding(1) var x_texels: texture_storage_2d<rgba32float, read>;
@group(0) @binding(2) var wk_texels: texture_storage_2d<rgba32float, read>;
// (texel, texel_window and shifted: shaders/lib/texel_window.wgsl, appended to this file.)

@compute @workgroup_size(WG)
fn forward_rows_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                       @builtin(local_invocation_index) lid: u32) {
    let at = rows_at(wid, nwg, lid);
    if (!at.valid) { return; }
    // Texels of a tap: cout / 4 per tap; the second group past cout repeats the first (its
    // sums are never stored).
    let per_tap = p.cout / 4u;
    let g0 = at.co0 / 4u;
    let g1 = min(g0 + 1u, per_tap - 1u);
    var a0 = vec4<f32>(0.0); var a1 = vec4<f32>(0.0); var a2 = vec4<f32>(0.0); var a3 = vec4<f32>(0.0);
    var a4 = vec4<f32>(0.0); var a5 = vec4<f32>(0.0); var a6 = vec4<f32>(0.0); var a7 = vec4<f32>(0.0);
    let ix0 = i32(at.ox0 * STRIDE) - i32(p.pad);
    for (var ci = 0u; ci < p.cin; ci++) {
        let x0 = (at.n * p.cin + ci) * p.h * p.w;
        for (var ky = 0u; ky < KSIZE; ky++) {
            let iy = i32(at.oy * STRIDE + ky) - i32(p.pad);
            if (iy < 0 || iy >= i32(p.h)) { continue; }
            var win: array<f32, MAX_FWD_WINDOW>;
            texel_window(x_texels, i32(x0 + u32(iy) * p.w) + ix0, 3u * STRIDE + KSIZE, ix0, p.w, &win);
            let tap0 = (ci * KSIZE + ky) * KSIZE;
            for (var kx = 0u; kx < KSIZE; kx++) {
                let xs = vec4<f32>(win[kx], win[STRIDE + kx], win[2u * STRIDE + kx], win[3u * STRIDE + kx]);
                let lo = texel(wk_texels, i32((tap0 + kx) * per_tap + g0));
                let hi = texel(wk_texels, i32((tap0 + kx) * per_tap + g1));
                a0 += lo.x * xs; a1 += lo.y * xs; a2 += lo.z * xs; a3 += lo.w * xs;
                a4 += hi.x * xs; a5 += hi.y * xs; a6 += hi.z * xs; a7 += hi.w * xs;
            }
        }
    }
    store_rows8(at, a0, a1, a2, a3, a4, a5, a6, a7);
}

// dx[n, ci, iy, ix] = gather_transposed(dy) (dy bound at 1).
@compute @workgroup_size(WG)
fn backward_input(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.n * p.cin * p.h * p.w) { return; }
    let ix = e % p.w;
    let iy = (e / p.w) % p.h;
    let ci = (e / (p.w * p.h)) % p.cin;
    let n = e / (p.w * p.h * p.cin);
    let acc = gather_transposed(n, ci, iy, ix);
    if (p.accumulate != 0u) { grad_out[e] = grad_out[e] + acc; } else { grad_out[e] = acc; }
}

// torch.nn.ConvTranspose2d, weight [Cin_t, Cout_t, k, k]: the same gather with the roles
// named for it — Params.cout/oh/ow describe the input x (Cin_t channels), Params.cin/h/w the
// output y (Cout_t channels, any size, so output_padding needs nothing here), plus the bias.
@compute @workgroup_size(WG)
fn transposed_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                      @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.n * p.cin * p.h * p.w) { return; }
    let ix = e % p.w;
    let iy = (e / p.w) % p.h;
    let ci = (e / (p.w * p.h)) % p.cin;
    let n = e / (p.w * p.h * p.cin);
    var acc = gather_transposed(n, ci, iy, ix);
    if (p.has_bias != 0u) { acc += bias[ci]; }
    y[e] = acc;
}

// dw[co, ci, ky, kx] = Σ_{n, oy, ox} dy[n, co, oy, ox] · x[n, ci, oy·s − pad + ky, ox·s − pad + kx].
@compute @workgroup_size(WG)
fn backward_weight(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) lid: u32) {
    let pair = wid.y * nwg.x + wid.x;
    // Uniform across the workgroup: the barriers below stay uniform.
    if (pair >= p.cout * p.cin) { return; }
    let co = pair / p.cin;
    let ci = pair % p.cin;
    let taps = p.k * p.k;
    var acc: array<f32, MAX_TAPS>;
    for (var t = 0u; t < MAX_TAPS; t++) { acc[t] = 0.0; }
    let plane = p.oh * p.ow;
    for (var n = 0u; n < p.n; n++) {
        let g0 = (n * p.cout + co) * plane;
        let x0 = (n * p.cin + ci) * p.h * p.w;
        for (var j = lid; j < plane; j += WG) {
            let ox = j % p.ow;
            let oy = j / p.ow;
            let gv = g[g0 + j];
            for (var ky = 0u; ky < p.k; ky++) {
                let iy = i32(oy * p.stride + ky) - i32(p.pad);
                if (iy < 0 || iy >= i32(p.h)) { continue; }
                for (var kx = 0u; kx < p.k; kx++) {
                    let ix = i32(ox * p.stride + kx) - i32(p.pad);
                    if (ix < 0 || ix >= i32(p.w)) { continue; }
                    acc[ky * p.k + kx] += gv * x_for_w[x0 + u32(iy) * p.w + u32(ix)];
                }
            }
        }
    }
    for (var t = 0u; t < taps; t++) { partial[t * WG + lid] = acc[t]; }
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride = stride / 2u) {
        if (lid < stride) {
            for (var t = 0u; t < taps; t++) {
                partial[t * WG + lid] = partial[t * WG + lid] + partial[t * WG + lid + stride];
            }
        }
        workgroupBarrier();
    }
    for (var t = lid; t < taps; t += WG) {
        let o = pair * taps + t;
        let v = partial[t * WG];
        if (p.accumulate != 0u) { grad_out[o] = grad_out[o] + v; } else { grad_out[o] = v; }
    }
}
