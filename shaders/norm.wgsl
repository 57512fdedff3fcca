// Row-wise L2 norm of a [rows, cols] matrix: out[r] = sqrt(sum_c x[r, c]^2)
// (torch.linalg.vector_norm(x, dim=1)), and its backward gx[r, c] = g[r] * x[r, c] / out[r],
// defined as 0 where the norm is 0 so the gradient stays finite (PyTorch does the same).
//
// Threading: forward, one thread per row; backward, one thread per element.
// Bindings (forward): 0 = Params, 1 = x, 2 = out.
// Bindings (backward): 0 = Params, 1 = x, 2 = g (per row), 3 = gx.

struct Params {
    rows: u32,
    cols: u32,
    accumulate: u32,
    _pad: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
@group(0) @binding(2) var<storage, read> g: array<f32>;
@group(0) @binding(3) var<storage, read_write> gx: array<f32>;

fn row_norm(r: u32) -> f32 {
    var s = 0.0;
    for (var c = 0u; c < p.cols; c++) {
        let v = x[r * p.cols + c];
        s += v * v;
    }
    return sqrt(s);
}

@compute @workgroup_size(WG)
fn l2norm_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let r = linear_index(wid, nwg, lid);
    if (r >= p.rows) { return; }
    out[r] = row_norm(r);
}

@compute @workgroup_size(WG)
fn l2norm_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                   @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.rows * p.cols) { return; }
    let r = e / p.cols;
    let n = row_norm(r);
    let v = select(0.0, g[r] * x[e] / n, n > 0.0);
    if (p.accumulate != 0u) { gx[e] = gx[e] + v; } else { gx[e] = v; }
}
