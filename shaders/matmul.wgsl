// Batched GEMM: C[b] = op(A[b]) · op(B[b]) (+ bias) (+ C[b] when accumulating), f32.
// Serves linear layers (y = x·Wᵀ + b, PyTorch's [out, in] weight) and pointwise (1×1)
// convolutions (Y[n] = W · X[n] per image).
//
//   op(A) is [M, K]: stored [M, K] row-major, or [K, M] when TRANS_A (so Aᵀ is read in place).
//   op(B) is [K, N]: stored [K, N] row-major, or [N, K] when TRANS_B.
//   bias_mode: 0 none, 1 one value per column n (linear), 2 one value per row m (convolution).
//   Batch b of each operand starts at b * *_batch_stride elements (0 shares one matrix).
//   sum_batches = 1 (naive and scalar-tiled kernels): C = Σ_b op(A[b])·op(B[b]), one C for
//   all batches (the weight gradient of a pointwise convolution, summed over images).
//
// Entry points:
//   gemm_naive   one thread per output element, workgroup of 64 along n, direct loads: the
//                baseline.
//   gemm_tiled_scalar  any layout: each thread computes an 8×8 block of C with 16 vec4
//                accumulators from scalar loads; workgroup 8×8 threads = a 64×64 block.
//   gemm_tiled   the fast path, for A stored K-major ([K, M], TRANS_A) and B stored [K, N],
//                with M, N, the batch strides and the offsets multiples of 4: every load is
//                a vec4, each thread computes an 8×16 block (32 vec4 accumulators held in
//                named variables, which lavapipe keeps in registers where arrays spill), and
//                stores are vec4. Per k: 2 + 4 vec4 loads feed 32 vec4 FMAs (through texel
//                mirrors four k steps per loop iteration, see tile_step4).
//                With PLANE4 > 0 (planes mode) B and C are NCHW batches of images whose
//                planes are 4·PLANE4 pixels, side by side as the columns of one product.
//   gemm_nt_dot  partial products P[b·chunks + j] = A[b][:, K_j] · B[b][:, K_j]ᵀ for A [M, K]
//                and B [N, K] both stored with K contiguous (a pointwise convolution's dY and
//                X per image: its weight gradient), K split into chunks of `chunk`: each
//                thread computes a 4×4 block from vec4 loads along K (8 loads feed 16 vec4
//                FMAs), so a small M×N still spreads over many threads; the caller sums the
//                partials in a fixed order. Needs M, N, K and chunk multiples of 4. In one
//                chunk with bias_mode 1 it is a linear layer's y = x·Wᵀ + b (x [M, K],
//                W [N, K]).
//   gemm_planes  gemm_tiled's planes mode for planes that are not a multiple of 4 pixels:
//                a pointwise convolution over a batch of small images in NCHW, read and
//                written in place column by column, so no transposes fill the tiles.
// In the tiled kernels loads outside the matrix are clamped to the last row/column (their
// products only feed outputs that are never stored), so the inner loops have no branches.
// Bindings: 0 = Params, 1 = A, 2 = B, 3 = bias (any buffer when bias_mode = 0), 4 = C.

struct Params {
    m: u32,
    n: u32,
    k: u32,
    batch: u32,
    a_batch_stride: u32,
    b_batch_stride: u32,
    c_batch_stride: u32,
    accumulate: u32,
    bias_mode: u32,
    sum_batches: u32,
    chunk: u32,          // gemm_nt_dot: K elements per partial product
    _pad2: u32,
}

override TRANS_A: bool = false;
override TRANS_B: bool = false;

// ACT and act(): lib/activation.wgsl.

fn act4(v: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(act(v.x), act(v.y), act(v.z), act(v.w));
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;
// The same bindings seen as vec4 by gemm_tiled.
@group(0) @binding(1) var<storage, read> a4: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> b4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias4: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> c4: array<vec4<f32>>;

fn load_a(base: u32, row: u32, kk: u32) -> f32 {
    if (TRANS_A) { return a[base + kk * p.m + row]; }
    return a[base + row * p.k + kk];
}

fn load_b(base: u32, kk: u32, col: u32) -> f32 {
    if (TRANS_B) { return b[base + col * p.k + kk]; }
    return b[base + kk * p.n + col];
}

fn epilogue(batch: u32, row: u32, col: u32, v: f32) {
    var r = v;
    if (p.bias_mode == 1u) { r += bias[col]; }
    if (p.bias_mode == 2u) { r += bias[row]; }
    let idx = batch * p.c_batch_stride + row * p.n + col;
    if (p.accumulate != 0u) { r += c[idx]; }
    c[idx] = act(r);
}

@compute @workgroup_size(64)
fn gemm_naive(@builtin(global_invocation_id) gid: vec3<u32>) {
    let col = gid.x;
    let row = gid.y;
    let batch = gid.z;
    if (col >= p.n || row >= p.m) { return; }
    let first = select(batch, 0u, p.sum_batches != 0u);
    let last = select(batch + 1u, p.batch, p.sum_batches != 0u);
    var acc = 0.0;
    for (var bb = first; bb < last; bb++) {
        let abase = bb * p.a_batch_stride;
        let bbase = bb * p.b_batch_stride;
        for (var kk = 0u; kk < p.k; kk++) {
            acc += load_a(abase, row, kk) * load_b(bbase, kk, col);
        }
    }
    epilogue(batch, row, col, acc);
}

const TM: u32 = 8u;
const TN: u32 = 8u;

@compute @workgroup_size(8, 8)
fn gemm_tiled_scalar(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col0 = (wid.x * 8u + lid.x) * TN;
    let row0 = (wid.y * 8u + lid.y) * TM;
    let batch = wid.z;
    let first = select(batch, 0u, p.sum_batches != 0u);
    let last = select(batch + 1u, p.batch, p.sum_batches != 0u);
    let last_row = p.m - 1u;
    let last_col = p.n - 1u;
    var rows: array<u32, 8>;
    var cols: array<u32, 8>;
    for (var i = 0u; i < TM; i++) { rows[i] = min(row0 + i, last_row); }
    for (var j = 0u; j < TN; j++) { cols[j] = min(col0 + j, last_col); }

    var acc: array<vec4<f32>, 16>;
    for (var i = 0u; i < 16u; i++) { acc[i] = vec4<f32>(0.0); }

    for (var bb = first; bb < last; bb++) {
        let abase = bb * p.a_batch_stride;
        let bbase = bb * p.b_batch_stride;
        for (var kk = 0u; kk < p.k; kk++) {
            let b0 = vec4<f32>(load_b(bbase, kk, cols[0]), load_b(bbase, kk, cols[1]),
                               load_b(bbase, kk, cols[2]), load_b(bbase, kk, cols[3]));
            let b1 = vec4<f32>(load_b(bbase, kk, cols[4]), load_b(bbase, kk, cols[5]),
                               load_b(bbase, kk, cols[6]), load_b(bbase, kk, cols[7]));
            for (var i = 0u; i < TM; i++) {
                let av = load_a(abase, rows[i], kk);
                acc[2u * i] = fma(vec4<f32>(av), b0, acc[2u * i]);
                acc[2u * i + 1u] = fma(vec4<f32>(av), b1, acc[2u * i + 1u]);
            }
        }
    }

    for (var i = 0u; i < TM; i++) {
        let row = row0 + i;
        if (row >= p.m) { break; }
        for (var j = 0u; j < TN; j++) {
            let col = col0 + j;
            if (col >= p.n) { break; }
            epilogue(batch, row, col, acc[2u * i + j / 4u][j % 4u]);
        }
    }
}

// The bias terms of one thread's 8×16 block, loaded once: per row (bias_mode 2, rows
// row0 .. row0 + 7 in two vec4s) or per column group (bias_mode 1). Clamped groups only
// reach rows and columns that are never stored.
struct BlockBias {
    rows0: vec4<f32>,
    rows1: vec4<f32>,
    cols: array<vec4<f32>, 4>,
}

fn block_bias(row0: u32, col0: u32) -> BlockBias {
    var bb: BlockBias; // zero-initialised
    let m4 = p.m / 4u;
    let n4 = p.n / 4u;
    if (p.bias_mode == 2u) {
        bb.rows0 = bias4[min(row0 / 4u, m4 - 1u)];
        bb.rows1 = bias4[min(row0 / 4u + 1u, m4 - 1u)];
    }
    if (p.bias_mode == 1u) {
        for (var j = 0u; j < 4u; j++) { bb.cols[j] = bias4[min(col0 / 4u + j, n4 - 1u)]; }
    }
    return bb;
}

// Stores columns col0 .. col0 + 15 of one row of C from four vec4 accumulators; `o` holds
// the vec4 index of each group of 4 columns in row 0, `row_stride` the vec4s per row;
// `row_bias` and `cols` are the row's terms of block_bias.
fn store_row16(row: u32, col0: u32, o: vec4<u32>, row_stride: u32, row_bias: f32, cols: array<vec4<f32>, 4>,
               v0: vec4<f32>, v1: vec4<f32>, v2: vec4<f32>, v3: vec4<f32>) {
    if (row >= p.m) { return; }
    let vs = array<vec4<f32>, 4>(v0, v1, v2, v3);
    for (var j = 0u; j < 4u; j++) {
        if (col0 + 4u * j >= p.n) { return; }
        let idx = o[j] + row * row_stride;
        var r = vs[j];
        if (p.bias_mode == 1u) { r += cols[j]; }
        if (p.bias_mode == 2u) { r += vec4<f32>(row_bias); }
        if (p.accumulate != 0u) { r += c4[idx]; }
        c4[idx] = act4(r);
    }
}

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

// Grid: x = blocks of 64 threads over the (M/4)·(N/4) output blocks, y (and z past 65 535) =
// partial index b·chunks + j, chunks = ceil(K / chunk) per batch.
// One gemm_nt_dot thread's block: its 4×4 outputs, and the vec4 ranges of A's and B's rows.
struct NtIndex {
    valid: bool,
    out: u32,      // vec4 index of the block's first output row in the partials
    n0: u32,       // the block's first column
    blocks_n: u32,
    a0: u32,
    b0: u32,
    kq: u32,       // vec4s per row
    q0: u32,
    q1: u32,
}

fn nt_index(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> NtIndex {
    var ix: NtIndex;
    ix.blocks_n = p.n / 4u;
    let t = wid.x * 64u + lid;
    let partial = wid.z * nwg.y + wid.y;
    let chunks = (p.k + p.chunk - 1u) / p.chunk;
    ix.valid = t < ix.blocks_n * (p.m / 4u) && partial < p.batch * chunks;
    let n0 = (t % ix.blocks_n) * 4u;
    let m0 = (t / ix.blocks_n) * 4u;
    let batch = partial / chunks;
    let k0 = (partial % chunks) * p.chunk;
    ix.kq = p.k / 4u;
    ix.q0 = k0 / 4u;
    ix.q1 = min(k0 + p.chunk, p.k) / 4u;
    ix.a0 = (batch * p.a_batch_stride) / 4u + m0 * ix.kq;
    ix.b0 = (batch * p.b_batch_stride) / 4u + n0 * ix.kq;
    ix.out = (partial * p.m + m0) * ix.blocks_n + n0 / 4u;
    ix.n0 = n0;
    return ix;
}

// The 4×4 block's 16 vec4 partial sums (each output is the sum of its vec4's lanes).
struct NtTile {
    c00: vec4<f32>, c01: vec4<f32>, c02: vec4<f32>, c03: vec4<f32>,
    c10: vec4<f32>, c11: vec4<f32>, c12: vec4<f32>, c13: vec4<f32>,
    c20: vec4<f32>, c21: vec4<f32>, c22: vec4<f32>, c23: vec4<f32>,
    c30: vec4<f32>, c31: vec4<f32>, c32: vec4<f32>, c33: vec4<f32>,
}

fn nt_step(t: ptr<function, NtTile>, x0: vec4<f32>, x1: vec4<f32>, x2: vec4<f32>, x3: vec4<f32>,
           y0: vec4<f32>, y1: vec4<f32>, y2: vec4<f32>, y3: vec4<f32>) {
    (*t).c00 = fma(x0, y0, (*t).c00); (*t).c01 = fma(x0, y1, (*t).c01); (*t).c02 = fma(x0, y2, (*t).c02); (*t).c03 = fma(x0, y3, (*t).c03);
    (*t).c10 = fma(x1, y0, (*t).c10); (*t).c11 = fma(x1, y1, (*t).c11); (*t).c12 = fma(x1, y2, (*t).c12); (*t).c13 = fma(x1, y3, (*t).c13);
    (*t).c20 = fma(x2, y0, (*t).c20); (*t).c21 = fma(x2, y1, (*t).c21); (*t).c22 = fma(x2, y2, (*t).c22); (*t).c23 = fma(x2, y3, (*t).c23);
    (*t).c30 = fma(x3, y0, (*t).c30); (*t).c31 = fma(x3, y1, (*t).c31); (*t).c32 = fma(x3, y2, (*t).c32); (*t).c33 = fma(x3, y3, (*t).c33);
}

// Two k steps of the block (x*, y* then x*b, y*b), each accumulator written once: lavapipe
// masks every write to a variable carried by a loop, so nt_step's 16 writes per step cost
// about what its FMAs do; here they are 16 per two steps, and the sums keep nt_step's order
// (the same bits).
fn nt_step2(t: ptr<function, NtTile>, x0: vec4<f32>, x1: vec4<f32>, x2: vec4<f32>, x3: vec4<f32>,
            y0: vec4<f32>, y1: vec4<f32>, y2: vec4<f32>, y3: vec4<f32>,
            x0b: vec4<f32>, x1b: vec4<f32>, x2b: vec4<f32>, x3b: vec4<f32>,
            y0b: vec4<f32>, y1b: vec4<f32>, y2b: vec4<f32>, y3b: vec4<f32>) {
    (*t).c00 = fma(x0b, y0b, fma(x0, y0, (*t).c00)); (*t).c01 = fma(x0b, y1b, fma(x0, y1, (*t).c01));
    (*t).c02 = fma(x0b, y2b, fma(x0, y2, (*t).c02)); (*t).c03 = fma(x0b, y3b, fma(x0, y3, (*t).c03));
    (*t).c10 = fma(x1b, y0b, fma(x1, y0, (*t).c10)); (*t).c11 = fma(x1b, y1b, fma(x1, y1, (*t).c11));
    (*t).c12 = fma(x1b, y2b, fma(x1, y2, (*t).c12)); (*t).c13 = fma(x1b, y3b, fma(x1, y3, (*t).c13));
    (*t).c20 = fma(x2b, y0b, fma(x2, y0, (*t).c20)); (*t).c21 = fma(x2b, y1b, fma(x2, y1, (*t).c21));
    (*t).c22 = fma(x2b, y2b, fma(x2, y2, (*t).c22)); (*t).c23 = fma(x2b, y3b, fma(x2, y3, (*t).c23));
    (*t).c30 = fma(x3b, y0b, fma(x3, y0, (*t).c30)); (*t).c31 = fma(x3b, y1b, fma(x3, y1, (*t).c31));
    (*t).c32 = fma(x3b, y2b, fma(x3, y2, (*t).c32)); (*t).c33 = fma(x3b, y3b, fma(x3, y3, (*t).c33));
}

// gemm_nt_dot's loop takes two k steps an iteration (nt_step2) where NT_K2.
override NT_K2: bool = false;

// With bias_mode 1 (one value per column n: a linear layer's product in one chunk, which the
// launcher checks) the bias is added to every row.
fn nt_store(ix: NtIndex, t: ptr<function, NtTile>) {
    let one = vec4<f32>(1.0);
    let o = ix.out;
    let bn = ix.blocks_n;
    var bv = vec4<f32>(0.0);
    if (p.bias_mode == 1u) { bv = bias4[ix.n0 / 4u]; }
    c4[o] = bv + vec4<f32>(dot((*t).c00, one), dot((*t).c01, one), dot((*t).c02, one), dot((*t).c03, one));
    c4[o + bn] = bv + vec4<f32>(dot((*t).c10, one), dot((*t).c11, one), dot((*t).c12, one), dot((*t).c13, one));
    c4[o + 2u * bn] = bv + vec4<f32>(dot((*t).c20, one), dot((*t).c21, one), dot((*t).c22, one), dot((*t).c23, one));
    c4[o + 3u * bn] = bv + vec4<f32>(dot((*t).c30, one), dot((*t).c31, one), dot((*t).c32, one), dot((*t).c33, one));
}

@compute @workgroup_size(64)
fn gemm_nt_dot(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let ix = nt_index(wid, nwg, lid);
    if (!ix.valid) { return; }
    let a0 = ix.a0;
    let b0 = ix.b0;
    let kq = ix.kq;
    var t: NtTile;
    var q = ix.q0;
    if (NT_K2) {
        for (; q + 1u < ix.q1; q += 2u) {
            let r = q + 1u;
            nt_step2(&t, a4[a0 + q], a4[a0 + kq + q], a4[a0 + 2u * kq + q], a4[a0 + 3u * kq + q],
                     b4[b0 + q], b4[b0 + kq + q], b4[b0 + 2u * kq + q], b4[b0 + 3u * kq + q],
                     a4[a0 + r], a4[a0 + kq + r], a4[a0 + 2u * kq + r], a4[a0 + 3u * kq + r],
                     b4[b0 + r], b4[b0 + kq + r], b4[b0 + 2u * kq + r], b4[b0 + 3u * kq + r]);
        }
    }
    for (; q < ix.q1; q++) {
        nt_step(&t, a4[a0 + q], a4[a0 + kq + q], a4[a0 + 2u * kq + q], a4[a0 + 3u * kq + q],
                b4[b0 + q], b4[b0 + kq + q], b4[b0 + 2u * kq + q], b4[b0 + 3u * kq + q]);
    }
    nt_store(ix, &t);
}

// gemm_nt_dot with A and B read through texel mirrors (the same vec4 indices).
@compute @workgroup_size(64)
fn gemm_nt_dot_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                      @builtin(local_invocation_index) lid: u32) {
    let ix = nt_index(wid, nwg, lid);
    if (!ix.valid) { return; }
    let a0 = ix.a0;
    let b0 = ix.b0;
    let kq = ix.kq;
    var t: NtTile;
    var q = ix.q0;
    if (NT_K2) {
        for (; q + 1u < ix.q1; q += 2u) {
            let r = q + 1u;
            nt_step2(&t, a_texel(a0 + q), a_texel(a0 + kq + q), a_texel(a0 + 2u * kq + q), a_texel(a0 + 3u * kq + q),
                     b_texel(b0 + q), b_texel(b0 + kq + q), b_texel(b0 + 2u * kq + q), b_texel(b0 + 3u * kq + q),
                     a_texel(a0 + r), a_texel(a0 + kq + r), a_texel(a0 + 2u * kq + r), a_texel(a0 + 3u * kq + r),
                     b_texel(b0 + r), b_texel(b0 + kq + r), b_texel(b0 + 2u * kq + r), b_texel(b0 + 3u * kq + r));
        }
    }
    for (; q < ix.q1; q++) {
        nt_step(&t, a_texel(a0 + q), a_texel(a0 + kq + q), a_texel(a0 + 2u * kq + q), a_texel(a0 + 3u * kq + q),
                b_texel(b0 + q), b_texel(b0 + kq + q), b_texel(b0 + 2u * kq + q), b_texel(b0 + 3u * kq + q));
    }
    nt_store(ix, &t);
}

// gemm_planes: C = A·B for a pointwise convolution over a batch of small images without
// transposing them: B is [images, K, PLANE] and C is [images, M, PLANE] (NCHW, PLANE = H·W),
// seen as [K, images·PLANE] and [M, images·PLANE], so the images fill the tiles as if they
// were one wide matrix. A is K-major [K, M] with M a multiple of 4 (vec4 loads, as
// gemm_tiled). Each thread computes 8 rows × 16 columns; the columns' offsets in B and C
// (image, pixel) are found once, before the K loop, and B and C are accessed column by
// column (a group of 4 columns may span two images). Only the scalar views of B, bias and C
// are used (a resource may be bound to one variable per entry point).
// p.n = images·PLANE; bias_mode 0 or 2 (per row); accumulate adds to C.
override PLANE: u32 = 1u;
// gemm_planes_texels: two k steps per loop iteration (see there).
override PLANE_K2: bool = false;

// Offsets of the columns c .. c + 3 (clamped to the last) in a [images, rows, PLANE] tensor.
fn plane_offset(c: u32, rows: u32) -> u32 {
    let col = min(c, p.n - 1u);
    let img = col / PLANE;
    return img * rows * PLANE + (col - img * PLANE);
}

fn plane_offsets(c: u32, rows: u32) -> vec4<u32> {
    return vec4<u32>(plane_offset(c, rows), plane_offset(c + 1u, rows), plane_offset(c + 2u, rows),
                     plane_offset(c + 3u, rows));
}

fn plane_b(o: vec4<u32>, kb: u32) -> vec4<f32> {
    return vec4<f32>(b[o.x + kb], b[o.y + kb], b[o.z + kb], b[o.w + kb]);
}

// Stores one row's 16 columns (four groups of 4 starting at col0) at C offsets o0..o3.
fn plane_store_row(row: u32, col0: u32, o0: vec4<u32>, o1: vec4<u32>, o2: vec4<u32>, o3: vec4<u32>,
                   v0: vec4<f32>, v1: vec4<f32>, v2: vec4<f32>, v3: vec4<f32>) {
    if (row >= p.m) { return; }
    let os = array<vec4<u32>, 4>(o0, o1, o2, o3);
    let vs = array<vec4<f32>, 4>(v0, v1, v2, v3);
    let rb = row * PLANE;
    var add = 0.0;
    if (p.bias_mode == 2u) { add = bias[row]; }
    for (var g = 0u; g < 4u; g++) {
        let col = col0 + 4u * g;
        if (col >= p.n) { return; }
        let o = os[g] + vec4<u32>(rb);
        let r = vs[g] + vec4<f32>(add);
        for (var i = 0u; i < 4u; i++) {
            if (col + i >= p.n) { return; }
            var v = r[i];
            if (p.accumulate != 0u) { v += c[o[i]]; }
            c[o[i]] = act(v);
        }
    }
}

@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_planes(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col0 = (wid.x * TILED_COLS + lid.x) * 16u;
    let row0 = (wid.y * TILED_ROWS + lid.y) * 8u;
    let m4 = p.m / 4u;
    let ra0 = min(row0 / 4u, m4 - 1u);
    let ra1 = min(row0 / 4u + 1u, m4 - 1u);
    let ob0 = plane_offsets(col0, p.k);
    let ob1 = plane_offsets(col0 + 4u, p.k);
    let ob2 = plane_offsets(col0 + 8u, p.k);
    let ob3 = plane_offsets(col0 + 12u, p.k);
    var t: Tile;
    for (var k = 0u; k < p.k; k++) {
        let kb = k * PLANE;
        let b0 = plane_b(ob0, kb);
        let b1 = plane_b(ob1, kb);
        let b2 = plane_b(ob2, kb);
        let b3 = plane_b(ob3, kb);
        let a0 = a4[k * m4 + ra0];
        let a1 = a4[k * m4 + ra1];
        tile_step(&t, a0, a1, b0, b1, b2, b3);
    }
    let oc0 = plane_offsets(col0, p.m);
    let oc1 = plane_offsets(col0 + 4u, p.m);
    let oc2 = plane_offsets(col0 + 8u, p.m);
    let oc3 = plane_offsets(col0 + 12u, p.m);
    plane_store_row(row0, col0, oc0, oc1, oc2, oc3, t.c0_0, t.c0_1, t.c0_2, t.c0_3);
    plane_store_row(row0 + 1u, col0, oc0, oc1, oc2, oc3, t.c1_0, t.c1_1, t.c1_2, t.c1_3);
    plane_store_row(row0 + 2u, col0, oc0, oc1, oc2, oc3, t.c2_0, t.c2_1, t.c2_2, t.c2_3);
    plane_store_row(row0 + 3u, col0, oc0, oc1, oc2, oc3, t.c3_0, t.c3_1, t.c3_2, t.c3_3);
    plane_store_row(row0 + 4u, col0, oc0, oc1, oc2, oc3, t.c4_0, t.c4_1, t.c4_2, t.c4_3);
    plane_store_row(row0 + 5u, col0, oc0, oc1, oc2, oc3, t.c5_0, t.c5_1, t.c5_2, t.c5_3);
    plane_store_row(row0 + 6u, col0, oc0, oc1, oc2, oc3, t.c6_0, t.c6_1, t.c6_2, t.c6_3);
    plane_store_row(row0 + 7u, col0, oc0, oc1, oc2, oc3, t.c7_0, t.c7_1, t.c7_2, t.c7_3);
}

// gemm_planes_texels: gemm_planes with A and B read through texel mirrors. A thread's 16
// columns are 16 consecutive pixels of one image (ceil(PLANE / 16) column tiles per image,
// the last one partial), so each k step needs the 16 consecutive values B[img, k, p0 ..
// p0 + 15]: 5 aligned texels, shifted by the row's misalignment r = (start % 4) into four
// vec4s, instead of 16 scalar loads. Shifted-in values past the plane's end only reach
// columns that are never stored.
fn shifted(lo: vec4<f32>, hi: vec4<f32>, r: u32) -> vec4<f32> {
    let v1 = vec4<f32>(lo.yzw, hi.x);
    let v2 = vec4<f32>(lo.zw, hi.xy);
    let v3 = vec4<f32>(lo.w, hi.xyz);
    return select(select(select(lo, v1, r == 1u), v2, r == 2u), v3, r == 3u);
}

// One k step's operands of gemm_planes_texels: A's two row groups at k, and B's 16 columns
// from element s on (5 aligned texels shifted by s's misalignment).
fn plane_step(s: u32, k: u32, m4: u32, ra0: u32, ra1: u32) -> Step {
    let q = s / 4u;
    let r = s % 4u;
    let x0 = b_texel(q);
    let x1 = b_texel(q + 1u);
    let x2 = b_texel(q + 2u);
    let x3 = b_texel(q + 3u);
    let x4 = b_texel(q + 4u);
    return Step(a_texel(k * m4 + ra0), a_texel(k * m4 + ra1), shifted(x0, x1, r), shifted(x1, x2, r),
                shifted(x2, x3, r), shifted(x3, x4, r));
}

// Two k steps of the tile, each accumulator written once (tile_step's order over k).
fn tile_step2(t: ptr<function, Tile>, s0: Step, s1: Step) {
    (*t).c0_0 = fma(vec4(s1.a0.x), s1.b0, fma(vec4(s0.a0.x), s0.b0, (*t).c0_0));
    (*t).c0_1 = fma(vec4(s1.a0.x), s1.b1, fma(vec4(s0.a0.x), s0.b1, (*t).c0_1));
    (*t).c0_2 = fma(vec4(s1.a0.x), s1.b2, fma(vec4(s0.a0.x), s0.b2, (*t).c0_2));
    (*t).c0_3 = fma(vec4(s1.a0.x), s1.b3, fma(vec4(s0.a0.x), s0.b3, (*t).c0_3));
    (*t).c1_0 = fma(vec4(s1.a0.y), s1.b0, fma(vec4(s0.a0.y), s0.b0, (*t).c1_0));
    (*t).c1_1 = fma(vec4(s1.a0.y), s1.b1, fma(vec4(s0.a0.y), s0.b1, (*t).c1_1));
    (*t).c1_2 = fma(vec4(s1.a0.y), s1.b2, fma(vec4(s0.a0.y), s0.b2, (*t).c1_2));
    (*t).c1_3 = fma(vec4(s1.a0.y), s1.b3, fma(vec4(s0.a0.y), s0.b3, (*t).c1_3));
    (*t).c2_0 = fma(vec4(s1.a0.z), s1.b0, fma(vec4(s0.a0.z), s0.b0, (*t).c2_0));
    (*t).c2_1 = fma(vec4(s1.a0.z), s1.b1, fma(vec4(s0.a0.z), s0.b1, (*t).c2_1));
    (*t).c2_2 = fma(vec4(s1.a0.z), s1.b2, fma(vec4(s0.a0.z), s0.b2, (*t).c2_2));
    (*t).c2_3 = fma(vec4(s1.a0.z), s1.b3, fma(vec4(s0.a0.z), s0.b3, (*t).c2_3));
    (*t).c3_0 = fma(vec4(s1.a0.w), s1.b0, fma(vec4(s0.a0.w), s0.b0, (*t).c3_0));
    (*t).c3_1 = fma(vec4(s1.a0.w), s1.b1, fma(vec4(s0.a0.w), s0.b1, (*t).c3_1));
    (*t).c3_2 = fma(vec4(s1.a0.w), s1.b2, fma(vec4(s0.a0.w), s0.b2, (*t).c3_2));
    (*t).c3_3 = fma(vec4(s1.a0.w), s1.b3, fma(vec4(s0.a0.w), s0.b3, (*t).c3_3));
    (*t).c4_0 = fma(vec4(s1.a1.x), s1.b0, fma(vec4(s0.a1.x), s0.b0, (*t).c4_0));
    (*t).c4_1 = fma(vec4(s1.a1.x), s1.b1, fma(vec4(s0.a1.x), s0.b1, (*t).c4_1));
    (*t).c4_2 = fma(vec4(s1.a1.x), s1.b2, fma(vec4(s0.a1.x), s0.b2, (*t).c4_2));
    (*t).c4_3 = fma(vec4(s1.a1.x), s1.b3, fma(vec4(s0.a1.x), s0.b3, (*t).c4_3));
    (*t).c5_0 = fma(vec4(s1.a1.y), s1.b0, fma(vec4(s0.a1.y), s0.b0, (*t).c5_0));
    (*t).c5_1 = fma(vec4(s1.a1.y), s1.b1, fma(vec4(s0.a1.y), s0.b1, (*t).c5_1));
    (*t).c5_2 = fma(vec4(s1.a1.y), s1.b2, fma(vec4(s0.a1.y), s0.b2, (*t).c5_2));
    (*t).c5_3 = fma(vec4(s1.a1.y), s1.b3, fma(vec4(s0.a1.y), s0.b3, (*t).c5_3));
    (*t).c6_0 = fma(vec4(s1.a1.z), s1.b0, fma(vec4(s0.a1.z), s0.b0, (*t).c6_0));
    (*t).c6_1 = fma(vec4(s1.a1.z), s1.b1, fma(vec4(s0.a1.z), s0.b1, (*t).c6_1));
    (*t).c6_2 = fma(vec4(s1.a1.z), s1.b2, fma(vec4(s0.a1.z), s0.b2, (*t).c6_2));
    (*t).c6_3 = fma(vec4(s1.a1.z), s1.b3, fma(vec4(s0.a1.z), s0.b3, (*t).c6_3));
    (*t).c7_0 = fma(vec4(s1.a1.w), s1.b0, fma(vec4(s0.a1.w), s0.b0, (*t).c7_0));
    (*t).c7_1 = fma(vec4(s1.a1.w), s1.b1, fma(vec4(s0.a1.w), s0.b1, (*t).c7_1));
    (*t).c7_2 = fma(vec4(s1.a1.w), s1.b2, fma(vec4(s0.a1.w), s0.b2, (*t).c7_2));
    (*t).c7_3 = fma(vec4(s1.a1.w), s1.b3, fma(vec4(s0.a1.w), s0.b3, (*t).c7_3));
}

// Stores the first `count` (≤ 16) of one row's 16 columns, which start at element `base`.
fn plane_store_run(row: u32, base: u32, count: u32, v0: vec4<f32>, v1: vec4<f32>, v2: vec4<f32>, v3: vec4<f32>) {
    if (row >= p.m) { return; }
    let vs = array<vec4<f32>, 4>(v0, v1, v2, v3);
    var add = 0.0;
    if (p.bias_mode == 2u) { add = bias[row]; }
    let o = base + row * PLANE;
    for (var j = 0u; j < count; j++) {
        var v = vs[j / 4u][j % 4u] + add;
        if (p.accumulate != 0u) { v += c[o + j]; }
        c[o + j] = act(v);
    }
}

// Where a gemm_planes_texels thread's block lies: its column tile (16 pixels of one image),
// image, first pixel and first row, and A's row groups.
struct PlaneTile {
    tile: u32,
    tiles: u32,
    images: u32,
    img: u32,
    p0: u32,
    row0: u32,
    m4: u32,
    ra0: u32,
    ra1: u32,
}

fn plane_tile(wid: vec3<u32>, lid: vec3<u32>) -> PlaneTile {
    var pt: PlaneTile;
    pt.tiles = (PLANE + 15u) / 16u;
    pt.tile = wid.x * TILED_COLS + lid.x;
    pt.images = p.n / PLANE;
    pt.img = min(pt.tile / pt.tiles, pt.images - 1u);
    pt.p0 = (pt.tile % pt.tiles) * 16u;
    pt.row0 = (wid.y * TILED_ROWS + lid.y) * 8u;
    pt.m4 = p.m / 4u;
    pt.ra0 = min(pt.row0 / 4u, pt.m4 - 1u);
    pt.ra1 = min(pt.row0 / 4u + 1u, pt.m4 - 1u);
    return pt;
}

// The k loop of gemm_planes_texels. With PLANE_K2, two k steps per iteration (tile_step2:
// each accumulator written once per two k), 7–10 % faster on planes of 510 pixels and 10 %
// slower on 135 (launcher's choice); gemm_tiled_texels' four (tile_step4) measured 0–20 %
// slower here, the four steps' 20 texels and their shifts spilling.
fn plane_products(pt: PlaneTile, t: ptr<function, Tile>) {
    var s = pt.img * p.k * PLANE + pt.p0; // element index of B[img, k, p0]
    let k2 = select(0u, p.k & ~1u, PLANE_K2);
    for (var k = 0u; k < k2; k += 2u) {
        tile_step2(t, plane_step(s, k, pt.m4, pt.ra0, pt.ra1), plane_step(s + PLANE, k + 1u, pt.m4, pt.ra0, pt.ra1));
        s += 2u * PLANE;
    }
    for (var k = k2; k < p.k; k++) {
        let st = plane_step(s, k, pt.m4, pt.ra0, pt.ra1);
        tile_step(t, st.a0, st.a1, st.b0, st.b1, st.b2, st.b3);
        s += PLANE;
    }
}

fn plane_store(pt: PlaneTile, t: ptr<function, Tile>) {
    let base = pt.img * p.m * PLANE + pt.p0;
    let count = min(16u, PLANE - pt.p0);
    let r = pt.row0;
    plane_store_run(r, base, count, (*t).c0_0, (*t).c0_1, (*t).c0_2, (*t).c0_3);
    plane_store_run(r + 1u, base, count, (*t).c1_0, (*t).c1_1, (*t).c1_2, (*t).c1_3);
    plane_store_run(r + 2u, base, count, (*t).c2_0, (*t).c2_1, (*t).c2_2, (*t).c2_3);
    plane_store_run(r + 3u, base, count, (*t).c3_0, (*t).c3_1, (*t).c3_2, (*t).c3_3);
    plane_store_run(r + 4u, base, count, (*t).c4_0, (*t).c4_1, (*t).c4_2, (*t).c4_3);
    plane_store_run(r + 5u, base, count, (*t).c5_0, (*t).c5_1, (*t).c5_2, (*t).c5_3);
    plane_store_run(r + 6u, base, count, (*t).c6_0, (*t).c6_1, (*t).c6_2, (*t).c6_3);
    plane_store_run(r + 7u, base, count, (*t).c7_0, (*t).c7_1, (*t).c7_2, (*t).c7_3);
}

@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_planes_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let pt = plane_tile(wid, lid);
    var t: Tile;
    plane_products(pt, &t);
    if (pt.tile >= pt.images * pt.tiles) { return; }
    plane_store(pt, &t);
}

// gemm_planes_texels and the statistics (see gemm_tiled_texels_stats): thread column q = the
// column tile, P = images · ⌈PLANE/16⌉.
@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_planes_texels_stats(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let pt = plane_tile(wid, lid);
    var t: Tile;
    plane_products(pt, &t);
    if (pt.tile >= pt.images * pt.tiles) { return; }
    plane_store(pt, &t);
    tile_stats(pt.row0, pt.p0, PLANE, pt.tile, pt.images * pt.tiles, &t);
}
