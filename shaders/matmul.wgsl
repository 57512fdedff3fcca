// Batched GEMM: C[b] = op(A[b]) · op(B[b]) (+ bias) (+ C[b] when accumulating), f32.
// Serves linear layers (y = x·Wᵀ + b, PyTorch's [out, in] weight) and pointwise (1×1)
// convolutions (Y[n] = W · X[n] per image).
//
//   op(A) is [M, K]: stored [M, K] row-major, or [K, M] when TRANS_A (so Aᵀ is read in place).
//   op(B) is [K, N]: stored [K, N] row-major, or [N, K] when TRANS_B.
//   bias_mode: 0 none, 1 one value per column n (linear), 2 one value per row m (convolution).
//   Batch b of each operand starts at b * *_batch_stride elements (0 shares one matrix).
//
// Entry points:
//   gemm_naive  one thread per output element, workgroup of 64 along n, direct loads: the baseline.
//   gemm_tiled  register tiling: each thread computes a TM×TN = 8×8 block with 16 vec4
//               accumulators; workgroup 8×8 threads = a 64×64 block of C. Loads outside the
//               matrix are clamped to the last row/column (their products only feed outputs
//               that are never stored), so the inner loop has no branches.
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
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

override TRANS_A: bool = false;
override TRANS_B: bool = false;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;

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
    c[idx] = r;
}

@compute @workgroup_size(64)
fn gemm_naive(@builtin(global_invocation_id) gid: vec3<u32>) {
    let col = gid.x;
    let row = gid.y;
    let batch = gid.z;
    if (col >= p.n || row >= p.m) { return; }
    let abase = batch * p.a_batch_stride;
    let bbase = batch * p.b_batch_stride;
    var acc = 0.0;
    for (var kk = 0u; kk < p.k; kk++) {
        acc += load_a(abase, row, kk) * load_b(bbase, kk, col);
    }
    epilogue(batch, row, col, acc);
}

const TM: u32 = 8u;
const TN: u32 = 8u;

@compute @workgroup_size(8, 8)
fn gemm_tiled(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col0 = (wid.x * 8u + lid.x) * TN;
    let row0 = (wid.y * 8u + lid.y) * TM;
    let batch = wid.z;
    let abase = batch * p.a_batch_stride;
    let bbase = batch * p.b_batch_stride;
    // Uniform per workgroup: the whole tile may be outside C on a ragged edge.
    let last_row = p.m - 1u;
    let last_col = p.n - 1u;
    var rows: array<u32, 8>;
    var cols: array<u32, 8>;
    for (var i = 0u; i < TM; i++) { rows[i] = min(row0 + i, last_row); }
    for (var j = 0u; j < TN; j++) { cols[j] = min(col0 + j, last_col); }

    var acc: array<vec4<f32>, 16>;
    for (var i = 0u; i < 16u; i++) { acc[i] = vec4<f32>(0.0); }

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
