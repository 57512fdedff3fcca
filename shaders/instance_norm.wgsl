// Instance normalisation (torch.nn.InstanceNorm2d with affine = True and no running
// statistics), NCHW f32, with the ReLU or the residual add that follows it fused in:
//   y = act(γ[c] · (x − μ) / √(σ² + eps) + β[c]) (+ r)
// μ and σ² are the mean and the biased variance of plane (n, c), as PyTorch computes them.
//
// Threading: one workgroup per plane. Two fixed-order passes over the plane (Σx, then
// Σ(x − μ)², which does not cancel as E[x²] − μ² does on image-scale values), each a strided
// per-thread sum and a tree over the workgroup; then one pass writes y. Deterministic.
// Bindings: 1 = x, 2 = γ, 3 = β, 4 = r (any buffer if residual = 0), 5 = y (rw).

struct Params {
    planes: u32,    // N·C
    channels: u32,  // C
    hw: u32,        // H·W
    relu: u32,      // 1: ReLU after the affine step
    residual: u32,  // 1: add r after the affine step (and after the ReLU when both are set)
    eps: f32,
    _pad0: u32,
    _pad1: u32,
}

const WG: u32 = 256u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> gamma: array<f32>;
@group(0) @binding(3) var<storage, read> beta: array<f32>;
@group(0) @binding(4) var<storage, read> r: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

var<workgroup> part: array<f32, WG>;

// The workgroup's sum of one value per thread, in a fixed order.
fn workgroup_sum(v: f32, lid: u32) -> f32 {
    part[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s / 2u) {
        if (lid < s) { part[lid] = part[lid] + part[lid + s]; }
        workgroupBarrier();
    }
    let total = part[0];
    workgroupBarrier();  // every thread has read part[0] before the next call overwrites it
    return total;
}

@compute @workgroup_size(WG)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let plane = wid.y * nwg.x + wid.x;
    // Uniform across the workgroup: the barriers below stay uniform.
    if (plane >= p.planes) { return; }
    let base = plane * p.hw;
    var s = 0.0;
    for (var i = lid; i < p.hw; i += WG) { s += x[base + i]; }
    let mean = workgroup_sum(s, lid) / f32(p.hw);
    var q = 0.0;
    for (var i = lid; i < p.hw; i += WG) {
        let d = x[base + i] - mean;
        q += d * d;
    }
    let variance = workgroup_sum(q, lid) / f32(p.hw);
    let c = plane % p.channels;
    let scale = gamma[c] / sqrt(variance + p.eps);
    let shift = beta[c] - mean * scale;
    for (var i = lid; i < p.hw; i += WG) {
        var v = x[base + i] * scale + shift;
        if (p.relu != 0u) { v = max(v, 0.0); }
        if (p.residual != 0u) { v += r[base + i]; }
        y[base + i] = v;
    }
}
