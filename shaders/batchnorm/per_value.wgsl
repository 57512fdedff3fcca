// BatchNorm2d (torch.nn.BatchNorm2d, affine, track_running_stats), NCHW f32, per channel c
// over the M = N·H·W values of that channel.
//
// Training: mean = Σx / M, var = Σ(x − mean)² / M (biased; one pass over x, each thread's
// share by Welford's update and the threads combined by Chan's formula, so a large mean does
// not cancel as in E[x²] − E[x]²), y = (x − mean)·invstd·γ + β with
// invstd = 1/sqrt(var + eps); running_mean ← (1 − f)·running_mean + f·mean and
// running_var ← (1 − f)·running_var + f·var·M/(M − 1) (unbiased), f = momentum (or 1/t for
// the cumulative average). Evaluation: mean and var are the running statistics.
// Backward (xhat = (x − mean)·invstd, sums over the channel):
//   dβ = Σ g,  dγ = Σ g·xhat,
//   training:   dx = γ·invstd·(g − dβ/M − xhat·dγ/M)
//   evaluation: dx = γ·invstd·g
// `saved` holds (mean, invstd) per channel; `sums` holds (Σ g, Σ g·xhat).
//
// Threading: the reductions (`stats`, `backward_reduce`) run one workgroup per channel:
// each thread walks a strided share of the channel's N·H·W values (flat, so a small plane
// still keeps every thread busy), then a fixed-order tree in workgroup memory combines them
// (deterministic, any M). `eval_stats` is one thread per channel; `normalize` and
// `backward_input` take PER_THREAD consecutive elements per thread over the flat tensor, the
// channel's constants folded once per thread (again where a plane ends). The plane size and
// channel count are override constants (HW, CHANNELS), so no thread divides by a uniform
// value (CPU SIMD scalarises that integer division).
// Bindings:
//   stats:           1 = x, 2 = saved (rw), 3 = running_mean (rw), 4 = running_var (rw)
//   eval_stats:      1 = running_mean, 2 = running_var, 3 = saved (rw)
//   normalize:       1 = x, 2 = saved, 3 = gamma, 4 = beta, 5 = y (rw)
//   backward_reduce: 1 = g, 2 = x, 3 = saved, 4 = sums (rw), 5 = dgamma (rw), 6 = dbeta (rw),
//                    7 = gamma, 8 = beta
//   backward_input:  1 = g, 2 = x, 3 = saved, 4 = sums, 5 = gamma, 6 = dx (rw), 7 = beta
//   stats4, normalize4, backward_reduce4, backward_input4: as their scalar twins, with x, y,
//                    g and dx read and written as vec4s (see "four elements at a time" below)
//
// With activation ≠ 0 the activation that follows the batch norm is fused in: normalize
// writes act(z) for z = x·scale + shift, and the backward kernels take the gradient of act(z),
// recompute z from x with the same expression (so the kinks fall exactly as in the forward)
// and multiply by act'(z), PyTorch's slopes at the kinks as elementwise.wgsl. z is never
// stored: two passes over the activations fewer each way.
//   fold:            1 = conv weight, 2 = running_mean, 3 = running_var, 4 = gamma, 5 = beta,
//                    6 = folded weight (rw), 7 = folded bias (rw)
//
// Inference folds evaluation-mode batch norm into the convolution before it (as PyTorch's
// fuse_conv_bn_eval): with scale = γ / sqrt(running_var + eps),
//   w'[o, ...] = w[o, ...]·scale[o],   b'[o] = β[o] − running_mean[o]·scale[o],
// so a pass over the activations becomes a pass over the (much smaller) weights. `fold`
// runs one thread per weight element: n = elements, c = output channels, hw = elements per
// output channel.

struct Params {
    n: u32,
    c: u32,
    hw: u32,
    update_running: u32,
    eps: f32,
    factor: f32,           // running-statistics update weight
    training: u32,
    accumulate_params: u32, // add into dgamma / dbeta
    accumulate_input: u32,  // add into dx
    activation: u32,        // fused after the normalisation: ACT_NONE, ACT_RELU, ACT_HARDSWISH
    _pad1: u32,
    _pad2: u32,
}

// Values of Params.activation (FusedActivation in src/ops/batchnorm.rs).
const ACT_NONE: u32 = 0u;
const ACT_RELU: u32 = 1u;
const ACT_HARDSWISH: u32 = 2u;

override WG: u32 = 64u;
override PER_THREAD: u32 = 8u; // consecutive elements of a plane per thread in the per-element passes

@group(0) @binding(0) var<uniform> p: Params;

@group(0) @binding(1) var<storage, read> x_s: array<f32>;
@group(0) @binding(2) var<storage, read_write> saved_s: array<f32>;
@group(0) @binding(3) var<storage, read_write> running_mean_s: array<f32>;
@group(0) @binding(4) var<storage, read_write> running_var_s: array<f32>;

@group(0) @binding(1) var<storage, read> running_mean_e: array<f32>;
@group(0) @binding(2) var<storage, read> running_var_e: array<f32>;
@group(0) @binding(3) var<storage, read_write> saved_e: array<f32>;

@group(0) @binding(2) var<storage, read> saved: array<f32>;
@group(0) @binding(3) var<storage, read> gamma_n: array<f32>;
@group(0) @binding(4) var<storage, read> beta_n: array<f32>;
@group(0) @binding(5) var<storage, read_write> y_n: array<f32>;

@group(0) @binding(1) var<storage, read> g: array<f32>;
@group(0) @binding(2) var<storage, read> x_b: array<f32>;
@group(0) @binding(3) var<storage, read> saved_b: array<f32>;
@group(0) @binding(4) var<storage, read_write> sums_rw: array<f32>;
@group(0) @binding(5) var<storage, read_write> dgamma: array<f32>;
@group(0) @binding(6) var<storage, read_write> dbeta: array<f32>;

@group(0) @binding(7) var<storage, read> gamma_r: array<f32>;
@group(0) @binding(8) var<storage, read> beta_r: array<f32>;

@group(0) @binding(4) var<storage, read> sums: array<f32>;
@group(0) @binding(7) var<storage, read> beta_i: array<f32>;
@group(0) @binding(5) var<storage, read> gamma_b: array<f32>;
@group(0) @binding(6) var<storage, read_write> dx: array<f32>;

var<workgroup> part_a: array<f32, WG>;
var<workgroup> part_b: array<f32, WG>;
var<workgroup> part_n: array<f32, WG>;

fn activate(z: f32) -> f32 {
    if (p.activation == ACT_RELU) { return max(z, 0.0); }
    if (p.activation == ACT_HARDSWISH) { return z * clamp(z + 3.0, 0.0, 6.0) / 6.0; }
    return z;
}

fn activate_grad(z: f32) -> f32 {
    if (p.activation == ACT_RELU) { return select(0.0, 1.0, z > 0.0); }
    if (p.activation == ACT_HARDSWISH) {
        if (z <= -3.0) { return 0.0; }
        if (z < 3.0) { return z / 3.0 + 0.5; }
        return 1.0;
    }
    return 1.0;
}

// The layer's plane size and channel count, specialised per layer shape: the passes index
// the tensor flat and divide only by these constants (a multiply and shift; division by a
// uniform value is scalarised on CPU SIMD), so small planes fill every SIMD lane.
override HW: u32 = 1u;
override CHANNELS: u32 = 1u;

// Index of the j-th value (j < N·HW, image-major) of channel c.
fn channel_element(c: u32, j: u32) -> u32 {
    let n = j / HW;
    return (n * CHANNELS + c) * HW + (j - n * HW);
}

// Tree-sums part_a (and part_b) over the workgroup; every thread must call it.
fn tree_sum(lid: u32) {
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride = stride / 2u) {
        if (lid < stride) {
            part_a[lid] = part_a[lid] + part_a[lid + stride];
            part_b[lid] = part_b[lid] + part_b[lid + stride];
        }
        workgroupBarrier();
    }
}

// Combines the threads' (count part_n, mean part_a, M2 part_b) in a fixed-order tree by
// Chan's formula (deterministic); every thread must call it.
fn chan_tree(lid: u32) {
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride = stride / 2u) {
        if (lid < stride && part_n[lid + stride] > 0.0) {
            let na = part_n[lid];
            let nb = part_n[lid + stride];
            let n = na + nb;
            let d = part_a[lid + stride] - part_a[lid];
            let f = nb / n;
            part_a[lid] = part_a[lid] + d * f;
            part_b[lid] = part_b[lid] + part_b[lid + stride] + d * d * na * f;
            part_n[lid] = n;
        }
        workgroupBarrier();
    }
}

@compute @workgroup_size(WG)
fn stats(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let c = wid.y * nwg.x + wid.x;
    // Uniform per workgroup, so the barriers in chan_tree stay uniform.
    if (c >= p.c) { return; }
    let count = p.n * HW;
    // Welford over this thread's share: count, mean, Σ(x − mean)².
    var k = 0.0;
    var mean_t = 0.0;
    var m2 = 0.0;
    for (var j = lid; j < count; j += WG) {
        let v = x_s[channel_element(c, j)];
        k += 1.0;
        let d = v - mean_t;
        mean_t += d / k;
        m2 += d * (v - mean_t);
    }
    part_n[lid] = k;
    part_a[lid] = mean_t;
    part_b[lid] = m2;
    chan_tree(lid);
    if (lid == 0u) {
        store_stats(c, part_a[0], part_b[0]);
    }
}

// Channel c's (mean, invstd) from its mean and Σ(x − mean)², and the running statistics.
fn store_stats(c: u32, mean: f32, m2: f32) {
    let m = f32(p.n * p.hw);
    let var_biased = m2 / m;
    saved_s[2u * c] = mean;
    saved_s[2u * c + 1u] = 1.0 / sqrt(var_biased + p.eps);
    if (p.update_running != 0u) {
        let unbiased = var_biased * m / max(m - 1.0, 1.0);
        running_mean_s[c] = (1.0 - p.factor) * running_mean_s[c] + p.factor * mean;
        running_var_s[c] = (1.0 - p.factor) * running_var_s[c] + p.factor * unbiased;
    }
}

@compute @workgroup_size(WG)
fn eval_stats(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let c = linear_index(wid, nwg, lid);
    if (c >= p.c) { return; }
    saved_e[2u * c] = running_mean_e[c];
    saved_e[2u * c + 1u] = 1.0 / sqrt(running_var_e[c] + p.eps);
}

// A thread's run of PER_THREAD consecutive elements of the flat tensor: the channel of the
// current element and the index where its plane ends.
struct PlaneCursor {
    c: u32,
    end: u32,
}

fn cursor_at(e0: u32) -> PlaneCursor {
    let plane = e0 / HW;
    return PlaneCursor(plane % CHANNELS, (plane + 1u) * HW);
}

fn next_plane(cur: ptr<function, PlaneCursor>) {
    (*cur).c = select((*cur).c + 1u, 0u, (*cur).c + 1u == CHANNELS);
    (*cur).end += HW;
}

// Moves to the next plane when e is its first element; true when the channel changed.
fn cursor_step(cur: ptr<function, PlaneCursor>, e: u32) -> bool {
    if (e != (*cur).end) { return false; }
    next_plane(cur);
    return true;
}

// normalize's y = x·scale + shift for channel c: (scale, shift).
fn normalize_constants(c: u32) -> vec2<f32> {
    let scale = saved[2u * c + 1u] * gamma_n[c];
    return vec2<f32>(scale, beta_n[c] - saved[2u * c] * scale);
}

@compute @workgroup_size(WG)
fn normalize(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let total = p.n * CHANNELS * HW;
    let e0 = linear_index(wid, nwg, lid) * PER_THREAD;
    if (e0 >= total) { return; }
    var cur = cursor_at(e0);
    var k = normalize_constants(cur.c);
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = e0 + j;
        if (e >= total) { break; }
        if (cursor_step(&cur, e)) { k = normalize_constants(cur.c); }
        y_n[e] = activate(x_s[e] * k.x + k.y);
    }
}

@compute @workgroup_size(WG)
fn backward_reduce(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) lid: u32) {
    let c = wid.y * nwg.x + wid.x;
    if (c >= p.c) { return; }
    let mean = saved_b[2u * c];
    let invstd = saved_b[2u * c + 1u];
    let scale = invstd * gamma_r[c];
    let shift = beta_r[c] - mean * scale;
    var sg = 0.0;
    var sgx = 0.0;
    for (var j = lid; j < p.n * HW; j += WG) {
        let e = channel_element(c, j);
        let xv = x_b[e];
        var gv = g[e];
        if (p.activation != 0u) { gv = gv * activate_grad(xv * scale + shift); }
        sg += gv;
        sgx += gv * (xv - mean) * invstd;
    }
    part_a[lid] = sg;
    part_b[lid] = sgx;
    tree_sum(lid);
    if (lid == 0u) {
        store_sums(c, part_a[0], part_b[0]);
    }
}

// Channel c's (Σ g, Σ g·x̂), and dβ, dγ (added to where asked).
fn store_sums(c: u32, sg: f32, sgx: f32) {
    sums_rw[2u * c] = sg;
    sums_rw[2u * c + 1u] = sgx;
    if (p.accumulate_params != 0u) {
        dbeta[c] = dbeta[c] + sg;
        dgamma[c] = dgamma[c] + sgx;
    } else {
        dbeta[c] = sg;
        dgamma[c] = sgx;
    }
}

// dx = a·g' + b·x + d per element (g' = g·act'(z) with z = x·a + shift when an activation is
// fused), the channel's constants folded once per thread and refolded where a plane ends:
//   training:   a = γ·invstd, b = −a·invstd·Σgx̂/M, d = −a·(Σg/M) − b·mean
//   evaluation: a = γ·invstd, b = d = 0
struct InputConstants {
    a: f32,
    shift: f32,
    b: f32,
    d: f32,
}

fn input_constants(c: u32) -> InputConstants {
    let mean = saved_b[2u * c];
    let invstd = saved_b[2u * c + 1u];
    let a = gamma_b[c] * invstd;
    var k = InputConstants(a, beta_i[c] - mean * a, 0.0, 0.0);
    if (p.training != 0u) {
        let m = f32(p.n * HW);
        k.b = -a * invstd * sums[2u * c + 1u] / m;
        k.d = -a * sums[2u * c] / m - k.b * mean;
    }
    return k;
}

@compute @workgroup_size(WG)
fn backward_input(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let total = p.n * CHANNELS * HW;
    let e0 = linear_index(wid, nwg, lid) * PER_THREAD;
    if (e0 >= total) { return; }
    var cur = cursor_at(e0);
    var k = input_constants(cur.c);
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = e0 + j;
        if (e >= total) { break; }
        if (cursor_step(&cur, e)) { k = input_constants(cur.c); }
        let xv = x_b[e];
        var gv = g[e];
        if (p.activation != 0u) { gv = gv * activate_grad(xv * k.a + k.shift); }
        let v = k.a * gv + k.b * xv + k.d;
        if (p.accumulate_input != 0u) { dx[e] = dx[e] + v; } else { dx[e] = v; }
    }
}

override FOLD_KMAJOR: bool = false;
@group(0) @binding(1) var<storage, read> conv_w: array<f32>;
@group(0) @binding(2) var<storage, read> fold_mean: array<f32>;
@group(0) @binding(3) var<storage, read> fold_var: array<f32>;
@group(0) @binding(4) var<storage, read> fold_gamma: array<f32>;
@group(0) @binding(5) var<storage, read> fold_beta: array<f32>;
@group(0) @binding(6) var<storage, read_write> folded_w: array<f32>;
@group(0) @binding(7) var<storage, read_write> folded_b: array<f32>;

@compute @workgroup_size(WG)
fn fold(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.n) { return; }
    let o = e / p.hw;
    let scale = fold_gamma[o] / sqrt(fold_var[o] + p.eps);
    // FOLD_KMAJOR: a pointwise weight [Cout, Cin] written as [Cin, Cout], the layout the
    // GEMM reads (no transpose after the fold).
    let dst = select(e, (e - o * p.hw) * p.c + o, FOLD_KMAJOR);
    folded_w[dst] = conv_w[e] * scale;
    if (e % p.hw == 0u) { folded_b[o] = fold_beta[o] - fold_mean[o] * scale; }
}

