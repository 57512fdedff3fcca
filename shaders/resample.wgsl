// Spatial resampling without arithmetic, NCHW f32, one thread per output element:
//   reflection_pad    torch.nn.ReflectionPad2d(pad): the border mirrored without repeating
//                     the edge (index −1 reads 1, index H reads H − 2); needs pad < H, W.
//   upsample_nearest  F.interpolate(mode = "nearest") by an integer factor: y[oy, ox] =
//                     x[oy / scale, ox / scale], which is PyTorch's floor(o · (1 / scale)).
// Bindings: 1 = x, 2 = y (rw).

struct Params {
    planes: u32,  // N·C
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    pad: u32,     // reflection_pad
    scale: u32,   // upsample_nearest
    _pad0: u32,
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

fn linear_index(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.y * nwg.x + wid.x) * WG + lid;
}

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
