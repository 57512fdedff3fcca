// FMA-peak kernel: the arithmetic ceiling of the adapter, measured in the same benchmark
// run as the GEMMs so each kernel's share of the ceiling is known. Not a model op.
//
// Each thread runs `iterations` rounds of 8 independent vec4 FMA chains (8 × 4 × 2 = 64
// FLOP per round), enough independent work to hide FMA latency, and writes one value so
// the compiler cannot remove the loop.
// Bindings: 0 = Params, 1 = out (read_write), one f32 per thread.

struct Params {
    threads: u32,
    iterations: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn peak(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = (wid.y * nwg.x + wid.x) * 64u + lid;
    if (i >= p.threads) { return; }
    let s = f32(i) * 1e-9;
    let m = vec4<f32>(0.9999, 0.9998, 0.9997, 0.9996);
    let a = vec4<f32>(1e-7, 2e-7, 3e-7, 4e-7);
    var x0 = vec4<f32>(s); var x1 = x0 + 1.0; var x2 = x0 + 2.0; var x3 = x0 + 3.0;
    var x4 = x0 + 4.0; var x5 = x0 + 5.0; var x6 = x0 + 6.0; var x7 = x0 + 7.0;
    for (var r = 0u; r < p.iterations; r++) {
        x0 = fma(x0, m, a); x1 = fma(x1, m, a); x2 = fma(x2, m, a); x3 = fma(x3, m, a);
        x4 = fma(x4, m, a); x5 = fma(x5, m, a); x6 = fma(x6, m, a); x7 = fma(x7, m, a);
    }
    let t = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7;
    out[i] = t.x + t.y + t.z + t.w;
}
