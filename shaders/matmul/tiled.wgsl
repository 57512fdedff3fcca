// PLANE4 > 0 (planes mode, see gemm_planes): B is [images, K, 4·PLANE4] and C
// [images, M, 4·PLANE4], the images side by side as the n = images·4·PLANE4 columns of one
// product; a group of 4 columns never spans two images. The vec4 index of column group g
// (0 .. n/4) in row 0 of a [images, rows, 4·PLANE4] tensor:
override PLANE4: u32 = 0u;

fn plane_group(g: u32, rows: u32) -> u32 {
    let plane4 = max(PLANE4, 1u); // never divides by the default 0
    let img = g / plane4;
    return img * rows * plane4 + (g - img * plane4);
}

// The 8×16 register tile of gemm_tiled and gemm_planes: 32 vec4 accumulators as named
// fields (lavapipe keeps a local struct's fields in registers where it spills arrays), c<row>_<column group>.
struct Tile {
    c0_0: vec4<f32>,
    c0_1: vec4<f32>,
    c0_2: vec4<f32>,
    c0_3: vec4<f32>,
    c1_0: vec4<f32>,
    c1_1: vec4<f32>,
    c1_2: vec4<f32>,
    c1_3: vec4<f32>,
    c2_0: vec4<f32>,
    c2_1: vec4<f32>,
    c2_2: vec4<f32>,
    c2_3: vec4<f32>,
    c3_0: vec4<f32>,
    c3_1: vec4<f32>,
    c3_2: vec4<f32>,
    c3_3: vec4<f32>,
    c4_0: vec4<f32>,
    c4_1: vec4<f32>,
    c4_2: vec4<f32>,
    c4_3: vec4<f32>,
    c5_0: vec4<f32>,
    c5_1: vec4<f32>,
    c5_2: vec4<f32>,
    c5_3: vec4<f32>,
    c6_0: vec4<f32>,
    c6_1: vec4<f32>,
    c6_2: vec4<f32>,
    c6_3: vec4<f32>,
    c7_0: vec4<f32>,
    c7_1: vec4<f32>,
    c7_2: vec4<f32>,
    c7_3: vec4<f32>,
}

// One k step of the tile: rows from A's two vec4s, four column groups of B.
fn tile_step(t: ptr<function, Tile>, a0: vec4<f32>, a1: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>,
             b3: vec4<f32>) {
    var s: vec4<f32>;
    s = vec4<f32>(a0.x);
    (*t).c0_0 = fma(s, b0, (*t).c0_0); (*t).c0_1 = fma(s, b1, (*t).c0_1); (*t).c0_2 = fma(s, b2, (*t).c0_2); (*t).c0_3 = fma(s, b3, (*t).c0_3);
    s = vec4<f32>(a0.y);
    (*t).c1_0 = fma(s, b0, (*t).c1_0); (*t).c1_1 = fma(s, b1, (*t).c1_1); (*t).c1_2 = fma(s, b2, (*t).c1_2); (*t).c1_3 = fma(s, b3, (*t).c1_3);
    s = vec4<f32>(a0.z);
    (*t).c2_0 = fma(s, b0, (*t).c2_0); (*t).c2_1 = fma(s, b1, (*t).c2_1); (*t).c2_2 = fma(s, b2, (*t).c2_2); (*t).c2_3 = fma(s, b3, (*t).c2_3);
    s = vec4<f32>(a0.w);
    (*t).c3_0 = fma(s, b0, (*t).c3_0); (*t).c3_1 = fma(s, b1, (*t).c3_1); (*t).c3_2 = fma(s, b2, (*t).c3_2); (*t).c3_3 = fma(s, b3, (*t).c3_3);
    s = vec4<f32>(a1.x);
    (*t).c4_0 = fma(s, b0, (*t).c4_0); (*t).c4_1 = fma(s, b1, (*t).c4_1); (*t).c4_2 = fma(s, b2, (*t).c4_2); (*t).c4_3 = fma(s, b3, (*t).c4_3);
    s = vec4<f32>(a1.y);
    (*t).c5_0 = fma(s, b0, (*t).c5_0); (*t).c5_1 = fma(s, b1, (*t).c5_1); (*t).c5_2 = fma(s, b2, (*t).c5_2); (*t).c5_3 = fma(s, b3, (*t).c5_3);
    s = vec4<f32>(a1.z);
    (*t).c6_0 = fma(s, b0, (*t).c6_0); (*t).c6_1 = fma(s, b1, (*t).c6_1); (*t).c6_2 = fma(s, b2, (*t).c6_2); (*t).c6_3 = fma(s, b3, (*t).c6_3);
    s = vec4<f32>(a1.w);
    (*t).c7_0 = fma(s, b0, (*t).c7_0); (*t).c7_1 = fma(s, b1, (*t).c7_1); (*t).c7_2 = fma(s, b2, (*t).c7_2); (*t).c7_3 = fma(s, b3, (*t).c7_3);
}

// One k step's operands of the tile: A's two row vec4s, B's four column groups.
struct Step {
    a0: vec4<f32>,
    a1: vec4<f32>,
    b0: vec4<f32>,
    b1: vec4<f32>,
    b2: vec4<f32>,
    b3: vec4<f32>,
}

// c + a.x·b0 + a.y·b1 + a.z·b2 + a.w·b3, fused in that order (tile_step's order over k).
fn fma4(c: vec4<f32>, a: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>) -> vec4<f32> {
    return fma(vec4<f32>(a.w), b3, fma(vec4<f32>(a.z), b2, fma(vec4<f32>(a.y), b1, fma(vec4<f32>(a.x), b0, c))));
}

// Four k steps of the tile, each accumulator written once: lavapipe masks every write to a
// variable carried by a loop (a load, a blend and a store), so tile_step's 32 writes per k
// cost more than its FMAs; here they are 32 per four k, and the sums keep tile_step's order.
fn tile_step4(t: ptr<function, Tile>, s0: Step, s1: Step, s2: Step, s3: Step) {
    let r0 = vec4<f32>(s0.a0.x, s1.a0.x, s2.a0.x, s3.a0.x);
    (*t).c0_0 = fma4((*t).c0_0, r0, s0.b0, s1.b0, s2.b0, s3.b0); (*t).c0_1 = fma4((*t).c0_1, r0, s0.b1, s1.b1, s2.b1, s3.b1);
    (*t).c0_2 = fma4((*t).c0_2, r0, s0.b2, s1.b2, s2.b2, s3.b2); (*t).c0_3 = fma4((*t).c0_3, r0, s0.b3, s1.b3, s2.b3, s3.b3);
    let r1 = vec4<f32>(s0.a0.y, s1.a0.y, s2.a0.y, s3.a0.y);
    (*t).c1_0 = fma4((*t).c1_0, r1, s0.b0, s1.b0, s2.b0, s3.b0); (*t).c1_1 = fma4((*t).c1_1, r1, s0.b1, s1.b1, s2.b1, s3.b1);
    (*t).c1_2 = fma4((*t).c1_2, r1, s0.b2, s1.b2, s2.b2, s3.b2); (*t).c1_3 = fma4((*t).c1_3, r1, s0.b3, s1.b3, s2.b3, s3.b3);
    let r2 = vec4<f32>(s0.a0.z, s1.a0.z, s2.a0.z, s3.a0.z);
    (*t).c2_0 = fma4((*t).c2_0, r2, s0.b0, s1.b0, s2.b0, s3.b0); (*t).c2_1 = fma4((*t).c2_1, r2, s0.b1, s1.b1, s2.b1, s3.b1);
    (*t).c2_2 = fma4((*t).c2_2, r2, s0.b2, s1.b2, s2.b2, s3.b2); (*t).c2_3 = fma4((*t).c2_3, r2, s0.b3, s1.b3, s2.b3, s3.b3);
    let r3 = vec4<f32>(s0.a0.w, s1.a0.w, s2.a0.w, s3.a0.w);
    (*t).c3_0 = fma4((*t).c3_0, r3, s0.b0, s1.b0, s2.b0, s3.b0); (*t).c3_1 = fma4((*t).c3_1, r3, s0.b1, s1.b1, s2.b1, s3.b1);
    (*t).c3_2 = fma4((*t).c3_2, r3, s0.b2, s1.b2, s2.b2, s3.b2); (*t).c3_3 = fma4((*t).c3_3, r3, s0.b3, s1.b3, s2.b3, s3.b3);
    let r4 = vec4<f32>(s0.a1.x, s1.a1.x, s2.a1.x, s3.a1.x);
    (*t).c4_0 = fma4((*t).c4_0, r4, s0.b0, s1.b0, s2.b0, s3.b0); (*t).c4_1 = fma4((*t).c4_1, r4, s0.b1, s1.b1, s2.b1, s3.b1);
    (*t).c4_2 = fma4((*t).c4_2, r4, s0.b2, s1.b2, s2.b2, s3.b2); (*t).c4_3 = fma4((*t).c4_3, r4, s0.b3, s1.b3, s2.b3, s3.b3);
    let r5 = vec4<f32>(s0.a1.y, s1.a1.y, s2.a1.y, s3.a1.y);
    (*t).c5_0 = fma4((*t).c5_0, r5, s0.b0, s1.b0, s2.b0, s3.b0); (*t).c5_1 = fma4((*t).c5_1, r5, s0.b1, s1.b1, s2.b1, s3.b1);
    (*t).c5_2 = fma4((*t).c5_2, r5, s0.b2, s1.b2, s2.b2, s3.b2); (*t).c5_3 = fma4((*t).c5_3, r5, s0.b3, s1.b3, s2.b3, s3.b3);
    let r6 = vec4<f32>(s0.a1.z, s1.a1.z, s2.a1.z, s3.a1.z);
    (*t).c6_0 = fma4((*t).c6_0, r6, s0.b0, s1.b0, s2.b0, s3.b0); (*t).c6_1 = fma4((*t).c6_1, r6, s0.b1, s1.b1, s2.b1, s3.b1);
    (*t).c6_2 = fma4((*t).c6_2, r6, s0.b2, s1.b2, s2.b2, s3.b2); (*t).c6_3 = fma4((*t).c6_3, r6, s0.b3, s1.b3, s2.b3, s3.b3);
    let r7 = vec4<f32>(s0.a1.w, s1.a1.w, s2.a1.w, s3.a1.w);
    (*t).c7_0 = fma4((*t).c7_0, r7, s0.b0, s1.b0, s2.b0, s3.b0); (*t).c7_1 = fma4((*t).c7_1, r7, s0.b1, s1.b1, s2.b1, s3.b1);
    (*t).c7_2 = fma4((*t).c7_2, r7, s0.b2, s1.b2, s2.b2, s3.b2); (*t).c7_3 = fma4((*t).c7_3, r7, s0.b3, s1.b3, s2.b3, s3.b3);
}

// The workgroup's shape (threads along n × along m, 64 in all) is specialised to the matrix:
// a short M (a projection to 16 or 24 channels) gets fewer thread rows and more columns, so
// no thread recomputes clamped rows that are never stored.
override TILED_COLS: u32 = 8u;
override TILED_ROWS: u32 = 8u;

// Where one gemm_tiled thread's block lies: its first row and column, A's two row groups,
// B's column groups at k = 0 and their step per k, C's column groups in row 0 and their step
// per row (all vec4 indices).
struct TiledIndex {
    row0: u32,
    col0: u32,
    a_base: u32,
    ra0: u32,
    ra1: u32,
    m4: u32,
    ob: vec4<u32>,
    k_stride: u32,
    oc: vec4<u32>,
    row_stride: u32,
}

fn tiled_index(wid: vec3<u32>, lid: vec3<u32>) -> TiledIndex {
    var ix: TiledIndex;
    ix.col0 = (wid.x * TILED_COLS + lid.x) * 16u;
    ix.row0 = (wid.y * TILED_ROWS + lid.y) * 8u;
    let batch = wid.z;
    ix.m4 = p.m / 4u;
    let n4 = p.n / 4u;
    ix.a_base = batch * p.a_batch_stride / 4u;
    let bbase = batch * p.b_batch_stride / 4u;
    // The two A row groups and the four B column groups, clamped.
    ix.ra0 = min(ix.row0 / 4u, ix.m4 - 1u);
    ix.ra1 = min(ix.row0 / 4u + 1u, ix.m4 - 1u);
    let g0 = ix.col0 / 4u;
    let cb = min(vec4<u32>(g0, g0 + 1u, g0 + 2u, g0 + 3u), vec4<u32>(n4 - 1u));
    ix.ob = vec4<u32>(bbase) + cb;
    ix.k_stride = n4;
    ix.oc = vec4<u32>(batch * p.c_batch_stride / 4u + g0) + vec4<u32>(0u, 1u, 2u, 3u);
    ix.row_stride = n4;
    if (PLANE4 > 0u) {
        ix.ob = vec4<u32>(plane_group(cb.x, p.k), plane_group(cb.y, p.k), plane_group(cb.z, p.k), plane_group(cb.w, p.k));
        ix.k_stride = PLANE4;
        ix.oc = vec4<u32>(plane_group(cb.x, p.m), plane_group(cb.y, p.m), plane_group(cb.z, p.m), plane_group(cb.w, p.m));
        ix.row_stride = PLANE4;
    }
    return ix;
}

fn tiled_store(ix: TiledIndex, t: ptr<function, Tile>) {
    let r = ix.row0;
    let c = ix.col0;
    let bb = block_bias(r, c);
    let o = ix.oc;
    let rs = ix.row_stride;
    let cb = bb.cols;
    store_row16(r, c, o, rs, bb.rows0.x, cb, (*t).c0_0, (*t).c0_1, (*t).c0_2, (*t).c0_3);
    store_row16(r + 1u, c, o, rs, bb.rows0.y, cb, (*t).c1_0, (*t).c1_1, (*t).c1_2, (*t).c1_3);
    store_row16(r + 2u, c, o, rs, bb.rows0.z, cb, (*t).c2_0, (*t).c2_1, (*t).c2_2, (*t).c2_3);
    store_row16(r + 3u, c, o, rs, bb.rows0.w, cb, (*t).c3_0, (*t).c3_1, (*t).c3_2, (*t).c3_3);
    store_row16(r + 4u, c, o, rs, bb.rows1.x, cb, (*t).c4_0, (*t).c4_1, (*t).c4_2, (*t).c4_3);
    store_row16(r + 5u, c, o, rs, bb.rows1.y, cb, (*t).c5_0, (*t).c5_1, (*t).c5_2, (*t).c5_3);
    store_row16(r + 6u, c, o, rs, bb.rows1.z, cb, (*t).c6_0, (*t).c6_1, (*t).c6_2, (*t).c6_3);
    store_row16(r + 7u, c, o, rs, bb.rows1.w, cb, (*t).c7_0, (*t).c7_1, (*t).c7_2, (*t).c7_3);
}

@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_tiled(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let ix = tiled_index(wid, lid);
    var t: Tile;
    for (var k = 0u; k < p.k; k++) {
        let kb = k * ix.k_stride;
        let ka = ix.a_base + k * ix.m4;
        tile_step(&t, a4[ka + ix.ra0], a4[ka + ix.ra1], b4[ix.ob.x + kb], b4[ix.ob.y + kb], b4[ix.ob.z + kb],
                  b4[ix.ob.w + kb]);
    }
    tiled_store(ix, &t);
}

// gemm_tiled with A and B read through texel mirrors (src/gpu/texels.rs): the same vec4
// indices, each a textureLoad of one rgba32float texel instead of a storage-buffer load.
@group(0) @binding(1) var a_texels: texture_storage_2d<rgba32float, read>;
@group(0) @binding(2) var b_texels: texture_storage_2d<rgba32float, read>;
const TEXEL_ROW: u32 = 4096u; // gpu::texels::ROW

fn a_texel(i: u32) -> vec4<f32> {
    return textureLoad(a_texels, vec2<u32>(i % TEXEL_ROW, i / TEXEL_ROW));
}

fn b_texel(i: u32) -> vec4<f32> {
    return textureLoad(b_texels, vec2<u32>(i % TEXEL_ROW, i / TEXEL_ROW));
}

@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_tiled_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let ix = tiled_index(wid, lid);
    var t: Tile;
    texel_products(ix, &t);
    tiled_store(ix, &t);
}

// The k loop of gemm_tiled_texels: four k steps per iteration, then the rest one by one.
fn texel_products(ix: TiledIndex, t: ptr<function, Tile>) {
    var k = 0u;
    for (; k + 4u <= p.k; k += 4u) {
        tile_step4(t, texel_step(ix, k), texel_step(ix, k + 1u), texel_step(ix, k + 2u), texel_step(ix, k + 3u));
    }
    for (; k < p.k; k++) {
        let s = texel_step(ix, k);
        tile_step(t, s.a0, s.a1, s.b0, s.b1, s.b2, s.b3);
    }
}

// ---- Batch-norm statistics in the epilogue (the *_stats kernels) ----
// The GEMM that produces a batch norm's input (a pointwise convolution: rows = channels) also
// writes, for every row and thread column q, the (count, mean, M2) of the values it stored
// there, into stats_out[row · P + q] (P thread columns in all); batchnorm.wgsl's stats_merge
// combines a channel's P triples by Chan's formula, so the statistics need no pass over the
// activations. The launcher allows neither bias, accumulation nor an activation, so the
// stored values are the accumulators.
@group(0) @binding(5) var<storage, read_write> stats_out: array<vec4<f32>>;

// (count, mean, M2) of the values of one row's 16 accumulators whose columns col0 + j lie
// below `end`: the mean first, then the squared deviations from it (no cancellation).
fn row_stats(col0: u32, end: u32, v0: vec4<f32>, v1: vec4<f32>, v2: vec4<f32>, v3: vec4<f32>) -> vec4<f32> {
    let lane = vec4<u32>(col0) + vec4<u32>(0u, 1u, 2u, 3u);
    let e = vec4<u32>(end);
    let in0 = lane < e;
    let in1 = lane + vec4<u32>(4u) < e;
    let in2 = lane + vec4<u32>(8u) < e;
    let in3 = lane + vec4<u32>(12u) < e;
    let zero = vec4<f32>(0.0);
    let one = vec4<f32>(1.0);
    let count = dot(select(zero, one, in0) + select(zero, one, in1) + select(zero, one, in2) + select(zero, one, in3), one);
    let sum = dot(select(zero, v0, in0), one) + dot(select(zero, v1, in1), one) + dot(select(zero, v2, in2), one) +
              dot(select(zero, v3, in3), one);
    let mean = sum / count;
    let d0 = select(zero, v0 - vec4<f32>(mean), in0);
    let d1 = select(zero, v1 - vec4<f32>(mean), in1);
    let d2 = select(zero, v2 - vec4<f32>(mean), in2);
    let d3 = select(zero, v3 - vec4<f32>(mean), in3);
    return vec4<f32>(count, mean, dot(d0, d0) + dot(d1, d1) + dot(d2, d2) + dot(d3, d3), 0.0);
}

// The tile's 8 rows of statistics at thread column q, for columns col0 .. below `end`.
fn tile_stats(row0: u32, col0: u32, end: u32, q: u32, parts: u32, t: ptr<function, Tile>) {
    let r = row0;
    let o = q + r * parts;
    if (r < p.m) { stats_out[o] = row_stats(col0, end, (*t).c0_0, (*t).c0_1, (*t).c0_2, (*t).c0_3); }
    if (r + 1u < p.m) { stats_out[o + parts] = row_stats(col0, end, (*t).c1_0, (*t).c1_1, (*t).c1_2, (*t).c1_3); }
    if (r + 2u < p.m) { stats_out[o + 2u * parts] = row_stats(col0, end, (*t).c2_0, (*t).c2_1, (*t).c2_2, (*t).c2_3); }
    if (r + 3u < p.m) { stats_out[o + 3u * parts] = row_stats(col0, end, (*t).c3_0, (*t).c3_1, (*t).c3_2, (*t).c3_3); }
    if (r + 4u < p.m) { stats_out[o + 4u * parts] = row_stats(col0, end, (*t).c4_0, (*t).c4_1, (*t).c4_2, (*t).c4_3); }
    if (r + 5u < p.m) { stats_out[o + 5u * parts] = row_stats(col0, end, (*t).c5_0, (*t).c5_1, (*t).c5_2, (*t).c5_3); }
    if (r + 6u < p.m) { stats_out[o + 6u * parts] = row_stats(col0, end, (*t).c6_0, (*t).c6_1, (*t).c6_2, (*t).c6_3); }
    if (r + 7u < p.m) { stats_out[o + 7u * parts] = row_stats(col0, end, (*t).c7_0, (*t).c7_1, (*t).c7_2, (*t).c7_3); }
}

// gemm_tiled_texels and the statistics: thread column q = batch · ⌈n/16⌉ + column tile, so
// P = batch · ⌈n/16⌉ (threads whose columns start past n store nothing).
@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_tiled_texels_stats(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let ix = tiled_index(wid, lid);
    var t: Tile;
    texel_products(ix, &t);
    tiled_store(ix, &t);
    if (ix.col0 >= p.n) { return; }
    let col_tiles = (p.n + 15u) / 16u;
    tile_stats(ix.row0, ix.col0, p.n, wid.z * col_tiles + ix.col0 / 16u, p.batch * col_tiles, &t);
}

// The operands of k step k of a gemm_tiled_texels thread.
fn texel_step(ix: TiledIndex, k: u32) -> Step {
    let kb = k * ix.k_stride;
    let ka = ix.a_base + k * ix.m4;
    return Step(a_texel(ka + ix.ra0), a_texel(ka + ix.ra1), b_texel(ix.ob.x + kb), b_texel(ix.ob.y + kb),
                b_texel(ix.ob.z + kb), b_texel(ix.ob.w + kb));
}

