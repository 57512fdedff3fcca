// Layout changes: concatenation along dimension 1 and 2-D transposition.
//
// Concatenation (torch.cat(xs, dim=1)) of tensors viewed as [outer, cols] (for NCHW, dim 1
// is the channel axis and each image's channels are one contiguous block):
//   insert:    dst[o, offset + j] (+)= src[o, j]        (forward, one call per input)
//   extract:   dst[o, j] (+)= src[o, offset + j]        (backward: the slice of the gradient)
// Transposition of a row-major [outer, part_cols] matrix into [part_cols, outer]
// (the GEMM's fast path wants its left operand K-major):
//   transpose: dst[j, o] = src[o, j]
// Swapping the first two axes of a row-major [A, B, R] tensor into [B, A, R] (NCHW ↔ CNHW,
// so a pointwise convolution over small images runs as one GEMM over all images):
//   swap01:    dst[b, a, r] = src[a, b, r]   (outer = A, part_cols = B, whole_cols = R)
// Transposing each matrix of a batch [B, I, J] into [B, J, I] (NCHW → NHWC per image):
//   transpose_batched: dst[b, j, i] = src[b, i, j]   (batches = B; I and J as constants)
//   one thread per destination element over a flat grid, so small matrices fill the lanes.
// Threading: one thread per element of the smaller tensor.
// Bindings: 0 = Params, 1 = src (read), 2 = dst (read_write).

struct Params {
    outer: u32,
    part_cols: u32,
    whole_cols: u32,
    offset: u32,
    accumulate: u32,
    batches: u32,           // transpose_batched: B
    _pad1: u32,
    _pad2: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(WG)
fn insert(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.outer * p.part_cols) { return; }
    let o = e / p.part_cols;
    let j = e % p.part_cols;
    let d = o * p.whole_cols + p.offset + j;
    if (p.accumulate != 0u) { dst[d] = dst[d] + src[e]; } else { dst[d] = src[e]; }
}

@compute @workgroup_size(WG)
fn extract(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.outer * p.part_cols) { return; }
    let o = e / p.part_cols;
    let j = e % p.part_cols;
    let v = src[o * p.whole_cols + p.offset + j];
    if (p.accumulate != 0u) { dst[e] = dst[e] + v; } else { dst[e] = v; }
}

@compute @workgroup_size(WG)
fn transpose(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.outer * p.part_cols) { return; }
    // e enumerates dst: row j of dst (column j of src), column o.
    let j = e / p.outer;
    let o = e % p.outer;
    dst[e] = src[o * p.part_cols + j];
}

// Grid: x = blocks over one dst plane [A, R], y (and z past 65 535) = b, so each element
// costs one integer division (by R) instead of three (CPU SIMD scalarises them).
@compute @workgroup_size(WG)
fn swap01(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let a_n = p.outer;
    let b_n = p.part_cols;
    let r_n = p.whole_cols;
    let i = wid.x * WG + lid;
    let b = wid.z * nwg.y + wid.y;
    if (i >= a_n * r_n || b >= b_n) { return; }
    // dst [B, A, R] at (b, a, r) = src [A, B, R] at (a, b, r).
    let a = i / r_n;
    let r = i - a * r_n;
    dst[b * a_n * r_n + i] = src[(a * b_n + b) * r_n + r];
}

// The matrix shape as override constants: one thread per destination element, in order (the
// writes are contiguous), its coordinates found by dividing by constants.
override T_ROWS: u32 = 1u;
override T_COLS: u32 = 1u;

@compute @workgroup_size(WG)
fn transpose_batched(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                     @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);     // (b·J + j)·I + i
    let bj = e / T_ROWS;
    let b = bj / T_COLS;
    if (b >= p.batches) { return; }
    let i = e - bj * T_ROWS;
    let j = bj - b * T_COLS;
    dst[e] = src[(b * T_ROWS + i) * T_COLS + j];
}

// transpose_batched writing four values per access where I is a multiple of 4: destination
// vec4 q holds dst[b, j, i .. i + 3] (one row j of one matrix), gathered from four rows of src.
@group(0) @binding(2) var<storage, read_write> dst4: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn transpose_batched4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                      @builtin(local_invocation_index) lid: u32) {
    let q = linear_index(wid, nwg, lid);
    let e = 4u * q;                          // (b·J + j)·I + i, i a multiple of 4
    let bj = e / T_ROWS;
    let b = bj / T_COLS;
    if (b >= p.batches) { return; }
    let i = e - bj * T_ROWS;
    let j = bj - b * T_COLS;
    let s = (b * T_ROWS + i) * T_COLS + j;
    dst4[q] = vec4<f32>(src[s], src[s + T_COLS], src[s + 2u * T_COLS], src[s + 3u * T_COLS]);
}
