// Spatial resampling without arithmetic, NCHW f32, one thread per output element:
//   reflection_pad    torch.nn.ReflectionPad2d(pad): the border mirrored without repeating
//                     the edge (index −1 reads 1, index H reads H − 2); needs pad < H, W.
//   upsample_nearest  F.interpolate(mode = "nearest") by an integer factor: y[oy, ox] =
//                     x[oy / scale, ox / scale], which is PyTorch's floor(o · (1 / scale)).
//   im2col            the patches of a k×k convolution (stride, zero padding) as a matrix:
//                     y[n, (ci·k + ky)·k + kx, oy, ox] = x[n, ci, oy·s − pad + ky, ox·s − pad + kx]
//                     (0 outside), so the convolution is one GEMM of the weight [Cout, Cin·k²]
//                     by [Cin·k², OH·OW] per image. Here `planes` = N·Cin.
//   im2col_transposed the same for a transposed convolution (x [N, Cin, H, W] → y of OH × OW):
//                     y[n, (ci·k + ky)·k + kx, oy, ox] = x[n, ci, (oy + pad − ky) / s, …] where
//                     s divides oy + pad − ky and the row is inside x (and so for columns),
//                     else 0; the GEMM's weight is w [Cin, Cout, k²] with its first axes swapped.
// Bindings: 1 = x, 2 = y (rw).

struct Params {
    planes: u32,  // N·C
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    pad: u32,     // reflection_pad, im2col
    scale: u32,   // upsample_nearest
    k: u32,       // im2col
    stride: u32,  // im2col
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

// The mirrored index of i in [0, n) for i in [−(n − 1), 2n − 2].
fn reflect(i: i32, n: u32) -> u32 {
    var j = abs(i);
    let last = i32(n) - 1;
    if (j > last) { j = 2 * last - j; }
    return u32(j);
}

@compute @workgroup_size(WG)
fn reflection_pad(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.planes * p.oh * p.ow) { return; }
    let ox = e % p.ow;
    let oy = (e / p.ow) % p.oh;
    let plane = e / (p.ow * p.oh);
    let iy = reflect(i32(oy) - i32(p.pad), p.h);
    let ix = reflect(i32(ox) - i32(p.pad), p.w);
    y[e] = x[(plane * p.h + iy) * p.w + ix];
}

@compute @workgroup_size(WG)
fn upsample_nearest(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                    @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    if (e >= p.planes * p.oh * p.ow) { return; }
    let ox = e % p.ow;
    let oy = (e / p.ow) % p.oh;
    let plane = e / (p.ow * p.oh);
    y[e] = x[(plane * p.h + oy / p.scale) * p.w + ox / p.scale];
}

@compute @workgroup_size(WG)
fn im2col(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    let taps = p.k * p.k;
    if (e >= p.planes * taps * p.oh * p.ow) { return; }
    let ox = e % p.ow;
    let oy = (e / p.ow) % p.oh;
    let tap = (e / (p.ow * p.oh)) % taps;
    let plane = e / (p.ow * p.oh * taps);
    let iy = i32(oy * p.stride + tap / p.k) - i32(p.pad);
    let ix = i32(ox * p.stride + tap % p.k) - i32(p.pad);
    var v = 0.0;
    if (iy >= 0 && iy < i32(p.h) && ix >= 0 && ix < i32(p.w)) {
        v = x[(plane * p.h + u32(iy)) * p.w + u32(ix)];
    }
    y[e] = v;
}

// The input index a transposed convolution's output o reads through tap t, or −1.
fn transposed_source(o: u32, t: u32, n: u32) -> i32 {
    let m = i32(o + p.pad) - i32(t);
    if (m < 0 || m % i32(p.stride) != 0) { return -1; }
    let i = u32(m) / p.stride;
    return select(-1, i32(i), i < n);
}

@compute @workgroup_size(WG)
fn im2col_transposed(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                     @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    let taps = p.k * p.k;
    if (e >= p.planes * taps * p.oh * p.ow) { return; }
    let ox = e % p.ow;
    let oy = (e / p.ow) % p.oh;
    let tap = (e / (p.ow * p.oh)) % taps;
    let plane = e / (p.ow * p.oh * taps);
    let iy = transposed_source(oy, tap / p.k, p.h);
    let ix = transposed_source(ox, tap % p.k, p.w);
    var v = 0.0;
    if (iy >= 0 && ix >= 0) { v = x[(plane * p.h + u32(iy)) * p.w + u32(ix)]; }
    y[e] = v;
}
