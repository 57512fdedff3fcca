// AdaptiveAvgPool2d (torch.nn.AdaptiveAvgPool2d) to any output size, NCHW f32. Output bin
// (oy, ox) averages rows [floor(oy·H/OH), ceil((oy+1)·H/OH)) and the same for columns, so
// bins may overlap when OH does not divide H. Global pooling is OH = OW = 1.
// Backward: dx[iy, ix] = Σ over the bins containing (iy, ix) of dy / (bin area); the bins
// containing row iy are oy ∈ [floor(iy·OH/H), ceil((iy+1)·OH/H)), a gather (no atomics).
//
// Threading: forward one thread per output, backward one thread per input.
// backward_global: global pooling (OH = OW = 1), dx = dy[plane] / (H·W) broadcast, with the
// plane size HW an override constant (no per-element division by a uniform value, which
// CPU SIMD scalarises, and none of the general bin arithmetic).
// Bindings: forward 1 = x, 2 = y (rw); backward 1 = dy, 2 = dx (rw).

struct Params {
    planes: u32,   // N·C
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    accumulate: u32,
    _pad0: u32,
    _pad1: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

fn bin_start(i: u32, size: u32, out: u32) -> u32 { return (i * size) / out; }
fn bin_end(i: u32, size: u32, out: u32) -> u32 { return ((i + 1u) * size + out - 1u) / out; }

@compute @workgroup_size(WG)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.planes * p.oh * p.ow) { return; }
    let ox = e % p.ow;
    let oy = (e / p.ow) % p.oh;
    let plane = e / (p.ow * p.oh);
    let y0 = bin_start(oy, p.h, p.oh);
    let y1 = bin_end(oy, p.h, p.oh);
    let x0 = bin_start(ox, p.w, p.ow);
    let x1 = bin_end(ox, p.w, p.ow);
    var acc = 0.0;
    for (var iy = y0; iy < y1; iy++) {
        let row = (plane * p.h + iy) * p.w;
        for (var ix = x0; ix < x1; ix++) { acc += src[row + ix]; }
    }
    dst[e] = acc / f32((y1 - y0) * (x1 - x0));
}

@compute @workgroup_size(WG)
fn backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.planes * p.h * p.w) { return; }
    let ix = e % p.w;
    let iy = (e / p.w) % p.h;
    let plane = e / (p.w * p.h);
    let oy0 = (iy * p.oh) / p.h;
    let oy1 = ((iy + 1u) * p.oh + p.h - 1u) / p.h;
    let ox0 = (ix * p.ow) / p.w;
    let ox1 = ((ix + 1u) * p.ow + p.w - 1u) / p.w;
    var acc = 0.0;
    for (var oy = oy0; oy < min(oy1, p.oh); oy++) {
        let ry = bin_end(oy, p.h, p.oh) - bin_start(oy, p.h, p.oh);
        for (var ox = ox0; ox < min(ox1, p.ow); ox++) {
            let rx = bin_end(ox, p.w, p.ow) - bin_start(ox, p.w, p.ow);
            acc += src[(plane * p.oh + oy) * p.ow + ox] / f32(ry * rx);
        }
    }
    if (p.accumulate != 0u) { dst[e] = dst[e] + acc; } else { dst[e] = acc; }
}

override HW: u32 = 1u;

@compute @workgroup_size(WG)
fn backward_global(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.planes * HW) { return; }
    let v = src[e / HW] * (1.0 / f32(HW));
    if (p.accumulate != 0u) { dst[e] = dst[e] + v; } else { dst[e] = v; }
}

// backward_global four values at a time (N·C·HW a multiple of 4, HW ≥ 4): a vec4 spans at
// most two planes and takes the second plane's dy in its later components. One storage-buffer
// access per four values of dx instead of one per value.
@group(0) @binding(2) var<storage, read_write> dst4: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn backward_global4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                    @builtin(local_invocation_index) lid: u32) {
    let i = linear_index(wid, nwg, lid);
    if (i >= p.planes * HW / 4u) { return; }
    let e = 4u * i;
    let plane = e / HW;
    var g = vec4<f32>(src[plane]);
    let end = (plane + 1u) * HW;
    if (e + 4u > end) {
        let past = vec4<u32>(e) + vec4<u32>(0u, 1u, 2u, 3u) >= vec4<u32>(end);
        g = select(g, vec4<f32>(src[plane + 1u]), past);
    }
    let v = g * (1.0 / f32(HW));
    if (p.accumulate != 0u) { dst4[i] = dst4[i] + v; } else { dst4[i] = v; }
}
