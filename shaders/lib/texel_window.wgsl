
// ---- shaders/lib/texel_window.wgsl, appended to the families that read row windows through
// texel mirrors (conv_depthwise, conv_dense): texel i of a mirror (src/gpu/texels.rs) holds
// elements 4i .. 4i + 3 of the mirrored range and sits at (i % TEXEL_ROW, i / TEXEL_ROW).

const TEXEL_ROW: u32 = 4096u; // gpu::texels::ROW
// The longest row window a kernel reads into registers (launcher-checked).
const MAX_FWD_WINDOW: u32 = 36u;
// Every window's misalignment (start % 4) where the launcher knows it is the same for all
// (rows a multiple of 4 wide, windows starting at a multiple of 4 minus the padding), so the
// shifts are fixed swizzles instead of selects per lane; 4: computed per window.
override WIN_SHIFT: u32 = 4u;

fn texel(t: texture_storage_2d<rgba32float, read>, q: i32) -> vec4<f32> {
    let i = u32(max(q, 0));
    return textureLoad(t, vec2<u32>(i % TEXEL_ROW, i / TEXEL_ROW));
}

// win[0 .. span] = elements start .. start + span of the mirrored tensor (start ≥ −8), those
// whose column ix0 + j lies outside 0 .. p_w replaced by zeros: ⌈span / 4⌉ + 1 aligned
// texels, shifted by start's misalignment. Texels before the first hold nothing of use, and
// their values only reach the zeroed columns.
fn texel_window(t: texture_storage_2d<rgba32float, read>, start: i32, span: u32, ix0: i32, p_w: u32,
                win: ptr<function, array<f32, MAX_FWD_WINDOW>>) {
    let q = (start + 8) / 4 - 2; // ⌊start / 4⌋ for start ≥ −8
    var r = u32(start - 4 * q);
    if (WIN_SHIFT < 4u) { r = WIN_SHIFT; }
    let span4 = (span + 3u) / 4u;
    var tx: array<vec4<f32>, 10>; // ⌈MAX_FWD_WINDOW / 4⌉ + 1
    for (var g = 0u; g <= span4; g++) { tx[g] = texel(t, q + i32(g)); }
    for (var g = 0u; g < span4; g++) {
        let v = shifted(tx[g], tx[g + 1u], r);
        for (var i = 0u; i < 4u; i++) {
            let j = 4u * g + i;
            if (j < span) {
                let ix = ix0 + i32(j);
                (*win)[j] = select(0.0, v[i], ix >= 0 && ix < i32(p_w));
            }
        }
    }
}

// The vec4 of elements 4g + r .. 4g + r + 3 from the texels holding them.
fn shifted(lo: vec4<f32>, hi: vec4<f32>, r: u32) -> vec4<f32> {
    let v1 = vec4<f32>(lo.yzw, hi.x);
    let v2 = vec4<f32>(lo.zw, hi.xy);
    let v3 = vec4<f32>(lo.w, hi.xyz);
    return select(select(select(lo, v1, r == 1u), v2, r == 2u), v3, r == 3u);
}
