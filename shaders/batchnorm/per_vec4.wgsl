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
