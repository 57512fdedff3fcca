// Sum and mean reductions over the middle axis of a [outer, reduce, inner] view, and the
// backward broadcast. Matches torch.sum / torch.mean over contiguous axes.
//
// Threading: `sum_tree` runs one workgroup per output element of one pass; the WG threads
// sum a strided slice of the element's chunk, then a fixed-order tree in workgroup memory
// combines them (deterministic: no atomics). A long axis is cut into `chunks` chunks per
// pass and reduced again by the launcher until one chunk remains. `sum_serial` gives each
// output to one thread (short axes, many outputs).
// Output layout of a pass: [outer, chunks, inner]; `scale` multiplies the result (1/n for a
// mean on the last pass).
// Bindings: 0 = Params, 1 = input (read), 2 = output (read_write).

struct Params {
    outer: u32,
    reduce: u32,
    inner: u32,
    chunk: u32,
    chunks: u32,
    accumulate: u32,
    scale: f32,
    _pad: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

var<workgroup> partial: array<f32, WG>;

fn output_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.y * nwg.x + wid.x;
}

@compute @workgroup_size(WG)
fn sum_tree(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let o = output_index(wid, nwg);
    let total = p.outer * p.chunks * p.inner;
    // All threads of a workgroup share o, so the barrier below is uniform.
    let valid = o < total;
    var acc = 0.0;
    if (valid) {
        let i = o % p.inner;
        let c = (o / p.inner) % p.chunks;
        let q = o / (p.inner * p.chunks);
        let start = c * p.chunk;
        let end = min(start + p.chunk, p.reduce);
        let base = q * p.reduce * p.inner + i;
        for (var r = start + lid; r < end; r += WG) {
            acc += src[base + r * p.inner];
        }
    }
    partial[lid] = acc;
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride = stride / 2u) {
        if (lid < stride) {
            partial[lid] = partial[lid] + partial[lid + stride];
        }
        workgroupBarrier();
    }
    if (valid && lid == 0u) {
        let v = partial[0] * p.scale;
        if (p.accumulate != 0u) { dst[o] = dst[o] + v; } else { dst[o] = v; }
    }
}

@compute @workgroup_size(WG)
fn sum_serial(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let o = output_index(wid, nwg) * WG + lid;
    if (o >= p.outer * p.inner) { return; }
    let i = o % p.inner;
    let q = o / p.inner;
    let base = q * p.reduce * p.inner + i;
    var acc = 0.0;
    for (var r = 0u; r < p.reduce; r++) {
        acc += src[base + r * p.inner];
    }
    let v = acc * p.scale;
    if (p.accumulate != 0u) { dst[o] = dst[o] + v; } else { dst[o] = v; }
}

// Backward of a reduction: dst[q, r, i] (+)= scale * src[q, i] for the [outer, reduce, inner] view.
@compute @workgroup_size(WG)
fn broadcast(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let e = output_index(wid, nwg) * WG + lid;
    if (e >= p.outer * p.reduce * p.inner) { return; }
    let i = e % p.inner;
    let q = e / (p.inner * p.reduce);
    let v = p.scale * src[q * p.inner + i];
    if (p.accumulate != 0u) { dst[e] = dst[e] + v; } else { dst[e] = v; }
}
