// Adam, fused: one dispatch per parameter tensor, matching torch.optim.Adam
// (amsgrad = False, maximize = False, the single-tensor path):
//   g  = grad + weight_decay * param                  (L2 penalty, as PyTorch's Adam)
//   m  = lerp(m, g, 1 - beta1)                        (exp_avg.lerp_)
//   v  = beta2 * v + (1 - beta2) * g * g              (exp_avg_sq.mul_.addcmul_)
//   param -= (lr / bc1) * m / (sqrt(v) / sqrt(bc2) + eps)
// with bc1 = 1 - beta1^step, bc2 = 1 - beta2^step computed on the CPU in f64.
//
// A non-finite gradient element sets bit 0 of status[slot] (an integer atomic, so the result
// is deterministic), which the trainer reads with the loss to stop naming the tensor.
//
// Threading: `step` one thread per element; `step4` four consecutive elements per thread
// through vec4 loads and stores (n a multiple of 4 and every binding 16-byte aligned: the
// launcher's choice), the same arithmetic per element, so both give the same bits.
// Bindings: 0 = Params, 1 = grad (read), 2 = param, 3 = m, 4 = v, 5 = status (read_write).

struct Params {
    n: u32,
    slot: u32,               // this tensor's entry in status
    _pad1: u32,
    _pad2: u32,
    beta2: f32,
    one_minus_beta1: f32,    // computed in f64, as PyTorch passes 1 - beta1 as a double
    one_minus_beta2: f32,
    eps: f32,
    weight_decay: f32,
    step_size: f32,          // lr / bc1
    bias_correction2_sqrt: f32,
    _pad3: f32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> grad: array<f32>;
@group(0) @binding(2) var<storage, read_write> param: array<f32>;
@group(0) @binding(3) var<storage, read_write> m: array<f32>;
@group(0) @binding(4) var<storage, read_write> v: array<f32>;
@group(0) @binding(5) var<storage, read_write> status: array<atomic<u32>>;

@compute @workgroup_size(WG)
fn step(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = (wid.y * nwg.x + wid.x) * WG + lid;
    if (i >= p.n) { return; }
    var g = grad[i];
    // Exponent all ones: inf or NaN (a bit test, immune to fast-math folding of g != g).
    if ((bitcast<u32>(g) & 0x7f800000u) == 0x7f800000u) { atomicOr(&status[p.slot], 1u); }
    if (p.weight_decay != 0.0) { g = g + p.weight_decay * param[i]; }
    let mi = m[i] + p.one_minus_beta1 * (g - m[i]);
    let vi = p.beta2 * v[i] + p.one_minus_beta2 * g * g;
    m[i] = mi;
    v[i] = vi;
    let denom = sqrt(vi) / p.bias_correction2_sqrt + p.eps;
    param[i] = param[i] - p.step_size * (mi / denom);
}

// The same bindings seen as vec4s (step4 uses only these; p.n counts scalars).
@group(0) @binding(1) var<storage, read> grad4: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> param4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> m4: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> v4: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn step4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let i = (wid.y * nwg.x + wid.x) * WG + lid;
    if (i >= p.n / 4u) { return; }
    var g = grad4[i];
    let exponents = bitcast<vec4<u32>>(g) & vec4<u32>(0x7f800000u);
    if (any(exponents == vec4<u32>(0x7f800000u))) { atomicOr(&status[p.slot], 1u); }
    if (p.weight_decay != 0.0) { g = g + p.weight_decay * param4[i]; }
    let mo = m4[i];
    let mi = mo + p.one_minus_beta1 * (g - mo);
    let vi = p.beta2 * v4[i] + p.one_minus_beta2 * g * g;
    m4[i] = mi;
    v4[i] = vi;
    let denom = sqrt(vi) / p.bias_correction2_sqrt + p.eps;
    param4[i] = param4[i] - p.step_size * (mi / denom);
}
