// The RelMobNet loss terms (paper, eq. 3): per pair i, the Euclidean distances
//   d_t[i] = ||t_hat[i] - t[i]||_2   and   d_q[i] = ||q_hat[i] - q[i]||_2,
// written as out[i] = (d_t, d_q); the loss is their sum over the batch (reduce.wgsl).
// Backward: g_t_hat[i] = g[i, 0] * (t_hat[i] - t[i]) / d_t[i], and the same for q; defined
// as 0 where the distance is 0, so the gradient stays finite when a prediction is exact.
// Targets receive no gradient.
//
// Threading: one thread per pair.
// Bindings (forward):  0 = Params, 1 = t_hat [B,3], 2 = q_hat [B,4], 3 = t [B,3], 4 = q [B,4], 5 = out [B,2].
// Bindings (backward): 0 = Params, 1 = t_hat, 2 = q_hat, 3 = t, 4 = q, 5 = g [B,2],
//                      6 = g_t_hat [B,3], 7 = g_q_hat [B,4].

struct Params {
    batch: u32,
    accumulate: u32,
    _pad0: u32,
    _pad1: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> t_hat: array<f32>;
@group(0) @binding(2) var<storage, read> q_hat: array<f32>;
@group(0) @binding(3) var<storage, read> t: array<f32>;
@group(0) @binding(4) var<storage, read> q: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<storage, read> g: array<f32>;
@group(0) @binding(6) var<storage, read_write> g_t_hat: array<f32>;
@group(0) @binding(7) var<storage, read_write> g_q_hat: array<f32>;

fn pair_index(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.y * nwg.x + wid.x) * WG + lid;
}

fn diff_t(i: u32) -> vec3<f32> {
    return vec3<f32>(t_hat[3u * i] - t[3u * i], t_hat[3u * i + 1u] - t[3u * i + 1u], t_hat[3u * i + 2u] - t[3u * i + 2u]);
}

fn diff_q(i: u32) -> vec4<f32> {
    return vec4<f32>(q_hat[4u * i] - q[4u * i], q_hat[4u * i + 1u] - q[4u * i + 1u],
                     q_hat[4u * i + 2u] - q[4u * i + 2u], q_hat[4u * i + 3u] - q[4u * i + 3u]);
}

@compute @workgroup_size(WG)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let i = pair_index(wid, nwg, lid);
    if (i >= p.batch) { return; }
    out[2u * i] = length(diff_t(i));
    out[2u * i + 1u] = length(diff_q(i));
}

@compute @workgroup_size(WG)
fn backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let i = pair_index(wid, nwg, lid);
    if (i >= p.batch) { return; }
    let dt = diff_t(i);
    let dq = diff_q(i);
    let nt = length(dt);
    let nq = length(dq);
    let gt = select(vec3<f32>(0.0), dt * (g[2u * i] / nt), nt > 0.0);
    let gq = select(vec4<f32>(0.0), dq * (g[2u * i + 1u] / nq), nq > 0.0);
    for (var c = 0u; c < 3u; c++) {
        let k = 3u * i + c;
        if (p.accumulate != 0u) { g_t_hat[k] = g_t_hat[k] + gt[c]; } else { g_t_hat[k] = gt[c]; }
    }
    for (var c = 0u; c < 4u; c++) {
        let k = 4u * i + c;
        if (p.accumulate != 0u) { g_q_hat[k] = g_q_hat[k] + gq[c]; } else { g_q_hat[k] = gq[c]; }
    }
}
