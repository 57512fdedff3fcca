// A host's rendered frame (a texture) → the model's normalised NCHW input, on the GPU, so a
// frame never leaves the GPU. Matches the PNG path (data/images.rs) on the same pixels:
//   1. colour: RGBA8 reads the stored values; RGBA8-sRGB and RGBA16F read linear light,
//      which is encoded to sRGB, the values an 8-bit sRGB PNG of the frame holds; for
//      RGBA8-sRGB the result is rounded to the nearest 1/255, which recovers the stored byte
//      exactly (the decode and pow are approximate on some adapters, by < 0.5/255);
//   2. resize to out_h keeping the aspect ratio, antialiased like PIL's bilinear filter
//      (a triangle filter widened by the downscale factor, normalised weights) — the 2-D
//      filter here is the product of the two 1-D filters the CPU applies in turn;
//   3. ImageNet normalisation, (v − mean) / std, written as three planes.
//
// Threading: one thread per output pixel; grid x: blocks of a row, y: the row.
// Bindings: 0 = Params, 1 = the frame (texture_2d<f32>, textureLoad), 2 = out [3, out_h, out_w].

struct Params {
    src_w: u32,
    src_h: u32,
    out_w: u32,
    out_h: u32,
    encode_srgb: u32,
    quantize8: u32,
    scale_x: f32,   // src_w / out_w
    scale_y: f32,   // src_h / out_h
}

override WG: u32 = 64u;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var frame: texture_2d<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

const MEAN = vec3<f32>(0.485, 0.456, 0.406);
const STD = vec3<f32>(0.229, 0.224, 0.225);

fn to_srgb(l: vec3<f32>) -> vec3<f32> {
    let c = clamp(l, vec3<f32>(0.0), vec3<f32>(1.0));
    let lo = c * 12.92;
    let hi = 1.055 * pow(c, vec3<f32>(1.0 / 2.4)) - 0.055;
    return select(hi, lo, c <= vec3<f32>(0.0031308));
}

fn texel(x: u32, y: u32) -> vec3<f32> {
    var v = textureLoad(frame, vec2<u32>(x, y), 0).rgb;
    if (p.encode_srgb != 0u) { v = to_srgb(v); }
    if (p.quantize8 != 0u) { v = round(v * 255.0) / 255.0; }
    return v;
}

// The first source index and count of one output coordinate's filter footprint.
fn footprint(o: u32, scale: f32, size: u32) -> vec3<f32> {
    let filter_scale = max(scale, 1.0);
    let center = (f32(o) + 0.5) * scale;
    let lo = max(floor(center - filter_scale + 0.5), 0.0);
    let hi = min(floor(center + filter_scale + 0.5), f32(size));
    return vec3<f32>(lo, hi, center);
}

fn weight(j: f32, center: f32, scale: f32) -> f32 {
    let x = (j - center + 0.5) / max(scale, 1.0);
    return max(1.0 - abs(x), 0.0);
}

@compute @workgroup_size(WG)
fn convert(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let ox = wid.x * WG + lid;
    let oy = wid.y;
    if (ox >= p.out_w || oy >= p.out_h) { return; }
    let fx = footprint(ox, p.scale_x, p.src_w);
    let fy = footprint(oy, p.scale_y, p.src_h);
    var acc = vec3<f32>(0.0);
    var wsum_x = 0.0;
    var wsum_y = 0.0;
    for (var sx = fx.x; sx < fx.y; sx += 1.0) { wsum_x += weight(sx, fx.z, p.scale_x); }
    for (var sy = fy.x; sy < fy.y; sy += 1.0) {
        let wy = weight(sy, fy.z, p.scale_y);
        wsum_y += wy;
        var row = vec3<f32>(0.0);
        for (var sx = fx.x; sx < fx.y; sx += 1.0) {
            row += weight(sx, fx.z, p.scale_x) * texel(u32(sx), u32(sy));
        }
        acc += wy * row;
    }
    let v = (acc / (wsum_x * wsum_y) - MEAN) / STD;
    let plane = p.out_w * p.out_h;
    let i = oy * p.out_w + ox;
    out[i] = v.x;
    out[plane + i] = v.y;
    out[2u * plane + i] = v.z;
}
