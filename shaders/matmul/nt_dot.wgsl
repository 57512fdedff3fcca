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

