// The channel-wise multiply of squeeze-excite (torchvision's SqueezeExcitation ends with
// `scale * input`): y[n, c, h, w] = x[n, c, h, w] · s[n, c]. The rest of the block (global
// average pool, fc1 + ReLU, fc2 + hard-sigmoid) is composed from the pool, linear and
// elementwise kernels.
// Backward: dx = dy · s (broadcast), ds[n, c] = Σ_hw dy · x.
//
// Threading: forward and backward_input one thread per element; backward_scale one
// workgroup per (n, c) plane with a fixed-order tree (deterministic), or, where there are
// enough planes to fill the machine, backward_scale_rows: one thread per plane (both sum in
// a fixed order).
// Bindings: forward:         1 = x, 2 = s, 3 = y (rw)
//           backward_input:  1 = dy, 2 = s, 3 = dx (rw)
//           backward_scale:  1 = dy, 2 = x, 3 = ds (rw)

struct Params {
    planes: u32,   // N·C
    hw: u32,
    accumulate: u32,
    _pad: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

var<workgroup> partial: array<f32, WG>;

// The plane size, an override constant: the per-element passes divide only by it (a multiply
// and shift; division by a uniform value is scalarised on CPU SIMD).
override HW: u32 = 1u;

// forward: a = x, b = s;  backward_input: a = dy, b = s.
fn scaled(e: u32) -> f32 {
    return a[e] * b[e / HW];
}

@compute @workgroup_size(WG)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.planes * HW) { return; }
    out[e] = scaled(e);
}

@compute @workgroup_size(WG)
fn backward_input(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.planes * HW) { return; }
    if (p.accumulate != 0u) { out[e] = out[e] + scaled(e); } else { out[e] = scaled(e); }
}

// a = dy, b = x: ds[plane] = Σ_i dy[plane, i] · x[plane, i].
@compute @workgroup_size(WG)
fn backward_scale(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let plane = wid.y * nwg.x + wid.x;
    // Uniform per workgroup: the barriers stay uniform.
    if (plane >= p.planes) { return; }
    var acc = 0.0;
    let base = plane * p.hw;
    for (var i = lid; i < p.hw; i += WG) { acc += a[base + i] * b[base + i]; }
    partial[lid] = acc;
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride = stride / 2u) {
        if (lid < stride) { partial[lid] = partial[lid] + partial[lid + stride]; }
        workgroupBarrier();
    }
    if (lid == 0u) {
        if (p.accumulate != 0u) { out[plane] = out[plane] + partial[0]; } else { out[plane] = partial[0]; }
    }
}

// backward_scale with one thread per plane summing its values in order: no barriers and no
// idle threads on small planes; the launcher picks it when there are many planes.
@compute @workgroup_size(WG)
fn backward_scale_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                       @builtin(local_invocation_index) lid: u32) {
    let plane = linear_index(wid, nwg, lid);
    if (plane >= p.planes) { return; }
    let base = plane * HW;
    var acc = 0.0;
    for (var i = 0u; i < HW; i++) { acc += a[base + i] * b[base + i]; }
    if (p.accumulate != 0u) { out[plane] = out[plane] + acc; } else { out[plane] = acc; }
}

// forward and backward_input four values at a time (forward4, backward_input4): the flat
// tensor as vec4s (N·C·HW a multiple of 4, HW ≥ 4, so a vec4 spans at most two planes and
// takes the second plane's scale in its later components). One storage-buffer access per
// four values of a and out instead of one per value.
@group(0) @binding(1) var<storage, read> a4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> out4: array<vec4<f32>>;

fn scaled4(i: u32) -> vec4<f32> {
    let e = 4u * i;
    let plane = e / HW;
    var s = vec4<f32>(b[plane]);
    let end = (plane + 1u) * HW;
    if (e + 4u > end) {
        let past = vec4<u32>(e) + vec4<u32>(0u, 1u, 2u, 3u) >= vec4<u32>(end);
        s = select(s, vec4<f32>(b[plane + 1u]), past);
    }
    return a4[i] * s;
}

@compute @workgroup_size(WG)
fn forward4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let i = linear_index(wid, nwg, lid);
    if (i >= p.planes * HW / 4u) { return; }
    out4[i] = scaled4(i);
}

@compute @workgroup_size(WG)
fn backward_input4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) lid: u32) {
    let i = linear_index(wid, nwg, lid);
    if (i >= p.planes * HW / 4u) { return; }
    if (p.accumulate != 0u) { out4[i] = out4[i] + scaled4(i); } else { out4[i] = scaled4(i); }
}
