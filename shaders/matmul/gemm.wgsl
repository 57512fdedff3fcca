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

