// Elementwise kernels on same-shape f32 tensors, forward and backward.
//
// Matches PyTorch:
//   relu(x)        = max(x, 0);              d/dx = 1 if x > 0 else 0 (0 at the kink)
//   hardswish(x)   = x * relu6(x + 3) / 6;   d/dx = 0 if x <= -3, x/3 + 1/2 if x < 3, else 1
//                                            (0 at x = -3 and 1 at x = 3, as PyTorch 2.x: the
//                                            kinks take the outer slope; checked by a fixture)
//   hardsigmoid(x) = relu6(x + 3) / 6;       d/dx = 1/6 if -3 < x < 3 else 0
// plus add (also four values per access: add4), mul, scale, fill and the in-place
// accumulate dst += alpha * src.
//
// Threading: one invocation handles PER_THREAD consecutive elements; workgroups form a
// 2-D grid (x fastest) so more than 65 535 workgroups fit one dispatch.
// Bindings: 0 = Params; then the inputs (read-only) and the output (read_write), as each
// entry point lists. Backward kernels read the forward input x and the output gradient gy
// and write gx; with accumulate = 1 they add into gx instead of overwriting it.

struct Params {
    n: u32,
    accumulate: u32,
    alpha: f32,
    _pad: u32,
}

override WG: u32 = 64u;
override PER_THREAD: u32 = 4u;

@group(0) @binding(0) var<uniform> p: Params;

// Unary: x -> out.  Binary: a, b -> out.  Backward: x, gy -> gx.
@group(0) @binding(1) var<storage, read> in0: array<f32>;
@group(0) @binding(2) var<storage, read> in1: array<f32>;
@group(0) @binding(3) var<storage, read_write> out3: array<f32>;

// Entry points with a single input write to binding 2.
@group(0) @binding(2) var<storage, read_write> out2: array<f32>;
// fill writes to binding 1.
@group(0) @binding(1) var<storage, read_write> out1: array<f32>;

fn first_index(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return ((wid.y * nwg.x + wid.x) * WG + lid) * PER_THREAD;
}

@compute @workgroup_size(WG)
fn fill(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) { out1[i] = p.alpha; }
    }
}

// out = alpha * x
@compute @workgroup_size(WG)
fn scale(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) { out2[i] = p.alpha * in0[i]; }
    }
}

// out += alpha * x  (out is binding 2, read_write)
@compute @workgroup_size(WG)
fn add_assign(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) { out2[i] = out2[i] + p.alpha * in0[i]; }
    }
}

@compute @workgroup_size(WG)
fn add(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
       @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) { out3[i] = in0[i] + in1[i]; }
    }
}

// add four values per access (N a multiple of 4, every operand 16-byte aligned): one vec4
// per thread, 3 vec4 accesses instead of 12 scalar ones and their bounds checks.
@group(0) @binding(1) var<storage, read> in0_4: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> in1_4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> out3_4: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn add4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = (wid.y * nwg.x + wid.x) * WG + lid;
    if (i < p.n / 4u) { out3_4[i] = in0_4[i] + in1_4[i]; }
}

@compute @workgroup_size(WG)
fn mul(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
       @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) {
            let v = in0[i] * in1[i];
            if (p.accumulate != 0u) { out3[i] = out3[i] + v; } else { out3[i] = v; }
        }
    }
}

fn relu6(x: f32) -> f32 {
    return clamp(x, 0.0, 6.0);
}

@compute @workgroup_size(WG)
fn relu_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) { out2[i] = max(in0[i], 0.0); }
    }
}

@compute @workgroup_size(WG)
fn hardswish_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                     @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) {
            let x = in0[i];
            out2[i] = x * relu6(x + 3.0) / 6.0;
        }
    }
}

@compute @workgroup_size(WG)
fn hardsigmoid_forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                       @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) { out2[i] = relu6(in0[i] + 3.0) / 6.0; }
    }
}

fn store_grad(i: u32, v: f32) {
    if (p.accumulate != 0u) { out3[i] = out3[i] + v; } else { out3[i] = v; }
}

@compute @workgroup_size(WG)
fn relu_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                 @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) { store_grad(i, select(0.0, in1[i], in0[i] > 0.0)); }
    }
}

@compute @workgroup_size(WG)
fn hardswish_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                      @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) {
            let x = in0[i];
            var d = 1.0;
            if (x <= -3.0) { d = 0.0; } else if (x < 3.0) { d = x / 3.0 + 0.5; }
            store_grad(i, in1[i] * d);
        }
    }
}

@compute @workgroup_size(WG)
fn hardsigmoid_backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                        @builtin(local_invocation_index) lid: u32) {
    let start = first_index(wid, nwg, lid);
    for (var j = 0u; j < PER_THREAD; j++) {
        let i = start + j;
        if (i < p.n) {
            let x = in0[i];
            store_grad(i, select(0.0, in1[i] / 6.0, x > -3.0 && x < 3.0));
        }
    }
}
