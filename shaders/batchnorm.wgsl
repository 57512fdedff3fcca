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

// The per-element passes four elements at a time (normalize4, backward_input4): the flat
// tensor as vec4s (N·C·HW a multiple of 4, HW ≥ 4, so a vec4 holds values of at most two
// planes). A thread takes PER_THREAD consecutive vec4s; where a plane ends inside a vec4 its
// later components take the next channel's constants. One storage-buffer access per four
// values instead of one per value, and one plane check per four.
@group(0) @binding(1) var<storage, read> x4_n: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> y4_n: array<vec4<f32>>;

fn activate4(z: vec4<f32>) -> vec4<f32> {
    if (p.activation == ACT_RELU) { return max(z, vec4<f32>(0.0)); }
    if (p.activation == ACT_HARDSWISH) { return z * clamp(z + 3.0, vec4<f32>(0.0), vec4<f32>(6.0)) / 6.0; }
    return z;
}

// Components of the vec4 at element e that lie past the current plane's end.
fn past_end(e: u32, end: u32) -> vec4<bool> {
    return vec4<u32>(e) + vec4<u32>(0u, 1u, 2u, 3u) >= vec4<u32>(end);
}

@compute @workgroup_size(WG)
fn normalize4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let total = p.n * CHANNELS * HW;
    let e0 = linear_index(wid, nwg, lid) * PER_THREAD * 4u;
    if (e0 >= total) { return; }
    var cur = cursor_at(e0);
    var k = normalize_constants(cur.c);
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = e0 + 4u * j;
        if (e >= total) { break; }
        var scale = vec4<f32>(k.x);
        var shift = vec4<f32>(k.y);
        if (e + 4u > cur.end) {
            let past = past_end(e, cur.end);
            next_plane(&cur);
            k = normalize_constants(cur.c);
            scale = select(scale, vec4<f32>(k.x), past);
            shift = select(shift, vec4<f32>(k.y), past);
        }
        y4_n[e / 4u] = activate4(x4_n[e / 4u] * scale + shift);
    }
}

@group(0) @binding(1) var<storage, read> g4: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> x4_b: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> dx4: array<vec4<f32>>;

// activate_grad per component (the same expressions, so the same values).
fn activate_grad4(z: vec4<f32>) -> vec4<f32> {
    if (p.activation == ACT_RELU) { return select(vec4<f32>(0.0), vec4<f32>(1.0), z > vec4<f32>(0.0)); }
    if (p.activation == ACT_HARDSWISH) {
        let inner = select(z / 3.0 + 0.5, vec4<f32>(1.0), z >= vec4<f32>(3.0));
        return select(inner, vec4<f32>(0.0), z <= vec4<f32>(-3.0));
    }
    return vec4<f32>(1.0);
}

// backward_input's constants for the 4 components of a vec4: the current channel's, and
// the next channel's where `past`.
struct InputConstants4 {
    a: vec4<f32>,
    shift: vec4<f32>,
    b: vec4<f32>,
    d: vec4<f32>,
}

fn splat_constants(k: InputConstants) -> InputConstants4 {
    return InputConstants4(vec4<f32>(k.a), vec4<f32>(k.shift), vec4<f32>(k.b), vec4<f32>(k.d));
}

fn take_past(k: InputConstants4, next: InputConstants, past: vec4<bool>) -> InputConstants4 {
    let n = splat_constants(next);
    return InputConstants4(select(k.a, n.a, past), select(k.shift, n.shift, past), select(k.b, n.b, past),
                           select(k.d, n.d, past));
}

@compute @workgroup_size(WG)
fn backward_input4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) lid: u32) {
    let total = p.n * CHANNELS * HW;
    let e0 = linear_index(wid, nwg, lid) * PER_THREAD * 4u;
    if (e0 >= total) { return; }
    var cur = cursor_at(e0);
    var k = input_constants(cur.c);
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = e0 + 4u * j;
        if (e >= total) { break; }
        var k4 = splat_constants(k);
        if (e + 4u > cur.end) {
            let past = past_end(e, cur.end);
            next_plane(&cur);
            k = input_constants(cur.c);
            k4 = take_past(k4, k, past);
        }
        let i = e / 4u;
        let xv = x4_b[i];
        var gv = g4[i];
        if (p.activation != 0u) { gv = gv * activate_grad4(xv * k4.a + k4.shift); }
        let v = k4.a * gv + k4.b * xv + k4.d;
        if (p.accumulate_input != 0u) { dx4[i] = dx4[i] + v; } else { dx4[i] = v; }
    }
}

@group(0) @binding(1) var<storage, read> x4_s: array<vec4<f32>>;

// The reductions four values at a time (stats4, backward_reduce4; N·C·HW a multiple of 4):
// plane n of channel c, elements s .. s + HW − 1 with s = (n·C + c)·HW, lies in at most
// masked_slots() aligned vec4s from ⌊s/4⌋; a vec4's components outside the plane (a
// neighbouring plane's values) are masked out. Where HW is a multiple of 4 the slots are
// exactly the plane's vec4s and nothing is masked.
fn masked_slots() -> u32 {
    if (HW % 4u == 0u) { return HW / 4u; }
    return (HW + 2u) / 4u + 1u;
}

struct MaskedSlot {
    v: u32,              // vec4 index, clamped to the tensor (a clamped slot is all masked)
    valid: vec4<bool>,
}

fn masked_slot(c: u32, j: u32) -> MaskedSlot {
    let slots = masked_slots();
    let n = j / slots;
    let s = (n * CHANNELS + c) * HW;
    let v = s / 4u + (j - n * slots);
    let e = vec4<u32>(4u * v) + vec4<u32>(0u, 1u, 2u, 3u);
    let valid = (e >= vec4<u32>(s)) & (e < vec4<u32>(s + HW));
    return MaskedSlot(min(v, p.n * CHANNELS * HW / 4u - 1u), valid);
}

// Chan's merge of (count, mean, M2) accumulators a and b, either possibly empty.
fn chan_merge(a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    if (b.x == 0.0) { return a; }
    if (a.x == 0.0) { return b; }
    let n = a.x + b.x;
    let d = b.y - a.y;
    let f = b.x / n;
    return vec3<f32>(n, a.y + d * f, a.z + b.z + d * d * a.x * f);
}

// stats with four Welford accumulators per thread, one per component (masked components do
// not count), merged by Chan's formula before the workgroup's tree.
@compute @workgroup_size(WG)
fn stats4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let c = wid.y * nwg.x + wid.x;
    if (c >= p.c) { return; }
    var k4 = vec4<f32>(0.0);
    var mean4 = vec4<f32>(0.0);
    var m2_4 = vec4<f32>(0.0);
    for (var j = lid; j < p.n * masked_slots(); j += WG) {
        let sl = masked_slot(c, j);
        let v = x4_s[sl.v];
        k4 += select(vec4<f32>(0.0), vec4<f32>(1.0), sl.valid);
        let d = v - mean4;
        mean4 += select(vec4<f32>(0.0), d / max(k4, vec4<f32>(1.0)), sl.valid);
        m2_4 += select(vec4<f32>(0.0), d * (v - mean4), sl.valid);
    }
    let lo = chan_merge(vec3<f32>(k4.x, mean4.x, m2_4.x), vec3<f32>(k4.y, mean4.y, m2_4.y));
    let hi = chan_merge(vec3<f32>(k4.z, mean4.z, m2_4.z), vec3<f32>(k4.w, mean4.w, m2_4.w));
    let all = chan_merge(lo, hi);
    part_n[lid] = all.x;
    part_a[lid] = all.y;
    part_b[lid] = all.z;
    chan_tree(lid);
    if (lid == 0u) {
        store_stats(c, part_a[0], part_b[0]);
    }
}

// backward_reduce with vec4 accumulators (components outside the channel's planes masked
// out), summed across components before the tree.
@compute @workgroup_size(WG)
fn backward_reduce4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                    @builtin(local_invocation_index) lid: u32) {
    let c = wid.y * nwg.x + wid.x;
    if (c >= p.c) { return; }
    let mean = saved_b[2u * c];
    let invstd = saved_b[2u * c + 1u];
    let scale = invstd * gamma_r[c];
    let shift = beta_r[c] - mean * scale;
    var sg = vec4<f32>(0.0);
    var sgx = vec4<f32>(0.0);
    for (var j = lid; j < p.n * masked_slots(); j += WG) {
        let sl = masked_slot(c, j);
        let xv = x4_b[sl.v];
        var gv = g4[sl.v];
        if (p.activation != 0u) { gv = gv * activate_grad4(xv * scale + shift); }
        sg += select(vec4<f32>(0.0), gv, sl.valid);
        sgx += select(vec4<f32>(0.0), gv * (xv - mean) * invstd, sl.valid);
    }
    part_a[lid] = (sg.x + sg.y) + (sg.z + sg.w);
    part_b[lid] = (sgx.x + sgx.y) + (sgx.z + sgx.w);
    tree_sum(lid);
    if (lid == 0u) {
        store_sums(c, part_a[0], part_b[0]);
    }
}

// stats from partial statistics instead of a pass over x: binding 1 holds, for each channel c,
// PARTS (count, mean, M2, −) triples of disjoint parts of its values, written by the
// convolution that produced x (matmul.wgsl's *_stats kernels) at c·PARTS + q. Each thread
// merges a strided share in order by Chan's formula, then the workgroup's fixed-order tree;
// the rest is stats' (p.n·p.hw values per channel).
override PARTS: u32 = 1u;

@compute @workgroup_size(WG)
fn stats_merge(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let c = wid.y * nwg.x + wid.x;
    if (c >= p.c) { return; } // uniform per workgroup: chan_tree's barriers stay uniform
    var acc = vec3<f32>(0.0);
    for (var j = lid; j < PARTS; j += WG) {
        acc = chan_merge(acc, x4_s[c * PARTS + j].xyz);
    }
    part_n[lid] = acc.x;
    part_a[lid] = acc.y;
    part_b[lid] = acc.z;
    chan_tree(lid);
    if (lid == 0u) {
        store_stats(c, part_a[0], part_b[0]);
    }
}
