// gemm_planes_tall_texels: gemm_planes_texels with a tall thread tile, 16 rows × 8 pixels
// of one image, for planes that 16-pixel tiles fill badly: a 3×6 plane's 18 pixels take 24
// computed columns in tiles of 8 against 32 in tiles of 16, a 6×11 plane's 66 take 72
// against 80. A k step loads as many texels as the wide tile's (4 of A for 16 rows, 3 of B
// for 8 pixels and their shift) for as many FMAs (16 × 8), so the work a thread does per
// stored value falls with the unused columns. Each output is the same k-ordered sum of fmas
// as in gemm_planes_texels (the same bits). No statistics twin: see src/ops/matmul/stats.rs.
struct TallTile {
    c0_0: vec4<f32>,
    c0_1: vec4<f32>,
    c1_0: vec4<f32>,
    c1_1: vec4<f32>,
    c2_0: vec4<f32>,
    c2_1: vec4<f32>,
    c3_0: vec4<f32>,
    c3_1: vec4<f32>,
    c4_0: vec4<f32>,
    c4_1: vec4<f32>,
    c5_0: vec4<f32>,
    c5_1: vec4<f32>,
    c6_0: vec4<f32>,
    c6_1: vec4<f32>,
    c7_0: vec4<f32>,
    c7_1: vec4<f32>,
    c8_0: vec4<f32>,
    c8_1: vec4<f32>,
    c9_0: vec4<f32>,
    c9_1: vec4<f32>,
    c10_0: vec4<f32>,
    c10_1: vec4<f32>,
    c11_0: vec4<f32>,
    c11_1: vec4<f32>,
    c12_0: vec4<f32>,
    c12_1: vec4<f32>,
    c13_0: vec4<f32>,
    c13_1: vec4<f32>,
    c14_0: vec4<f32>,
    c14_1: vec4<f32>,
    c15_0: vec4<f32>,
    c15_1: vec4<f32>,
}

struct TallStep {
    a0: vec4<f32>,
    a1: vec4<f32>,
    a2: vec4<f32>,
    a3: vec4<f32>,
    b0: vec4<f32>,
    b1: vec4<f32>,
}

// Where a gemm_planes_tall_texels thread's block lies: its column tile (8 pixels of one
// image), image, first pixel, first row (of 16) and A's four row groups.
struct TallAt {
    tile: u32,
    tiles: u32,
    images: u32,
    img: u32,
    p0: u32,
    row0: u32,
    m4: u32,
    ra: vec4<u32>,
}

fn tall_at(wid: vec3<u32>, lid: vec3<u32>) -> TallAt {
    var at: TallAt;
    at.tiles = (PLANE + 7u) / 8u;
    at.tile = wid.x * TILED_COLS + lid.x;
    at.images = p.n / PLANE;
    at.img = min(at.tile / at.tiles, at.images - 1u);
    at.p0 = (at.tile % at.tiles) * 8u;
    at.row0 = (wid.y * TILED_ROWS + lid.y) * 16u;
    at.m4 = p.m / 4u;
    let g = at.row0 / 4u;
    let last = vec4<u32>(at.m4 - 1u);
    at.ra = min(vec4<u32>(g, g + 1u, g + 2u, g + 3u), last);
    return at;
}

// One k step's operands: A's four row groups at k, B's 8 columns from element s on (3
// aligned texels shifted by s's misalignment; the lanes past the plane's end are never stored).
fn tall_step(s: u32, k: u32, at: TallAt) -> TallStep {
    let q = s / 4u;
    let r = s % 4u;
    let x0 = b_texel(q);
    let x1 = b_texel(q + 1u);
    let x2 = b_texel(q + 2u);
    let ka = k * at.m4;
    return TallStep(a_texel(ka + at.ra.x), a_texel(ka + at.ra.y), a_texel(ka + at.ra.z), a_texel(ka + at.ra.w),
                    shifted(x0, x1, r), shifted(x1, x2, r));
}

fn tall_tile_step(t: ptr<function, TallTile>, st: TallStep) {
    var s: vec4<f32>;
    s = vec4<f32>(st.a0.x);
    (*t).c0_0 = fma(s, st.b0, (*t).c0_0); (*t).c0_1 = fma(s, st.b1, (*t).c0_1);
    s = vec4<f32>(st.a0.y);
    (*t).c1_0 = fma(s, st.b0, (*t).c1_0); (*t).c1_1 = fma(s, st.b1, (*t).c1_1);
    s = vec4<f32>(st.a0.z);
    (*t).c2_0 = fma(s, st.b0, (*t).c2_0); (*t).c2_1 = fma(s, st.b1, (*t).c2_1);
    s = vec4<f32>(st.a0.w);
    (*t).c3_0 = fma(s, st.b0, (*t).c3_0); (*t).c3_1 = fma(s, st.b1, (*t).c3_1);
    s = vec4<f32>(st.a1.x);
    (*t).c4_0 = fma(s, st.b0, (*t).c4_0); (*t).c4_1 = fma(s, st.b1, (*t).c4_1);
    s = vec4<f32>(st.a1.y);
    (*t).c5_0 = fma(s, st.b0, (*t).c5_0); (*t).c5_1 = fma(s, st.b1, (*t).c5_1);
    s = vec4<f32>(st.a1.z);
    (*t).c6_0 = fma(s, st.b0, (*t).c6_0); (*t).c6_1 = fma(s, st.b1, (*t).c6_1);
    s = vec4<f32>(st.a1.w);
    (*t).c7_0 = fma(s, st.b0, (*t).c7_0); (*t).c7_1 = fma(s, st.b1, (*t).c7_1);
    s = vec4<f32>(st.a2.x);
    (*t).c8_0 = fma(s, st.b0, (*t).c8_0); (*t).c8_1 = fma(s, st.b1, (*t).c8_1);
    s = vec4<f32>(st.a2.y);
    (*t).c9_0 = fma(s, st.b0, (*t).c9_0); (*t).c9_1 = fma(s, st.b1, (*t).c9_1);
    s = vec4<f32>(st.a2.z);
    (*t).c10_0 = fma(s, st.b0, (*t).c10_0); (*t).c10_1 = fma(s, st.b1, (*t).c10_1);
    s = vec4<f32>(st.a2.w);
    (*t).c11_0 = fma(s, st.b0, (*t).c11_0); (*t).c11_1 = fma(s, st.b1, (*t).c11_1);
    s = vec4<f32>(st.a3.x);
    (*t).c12_0 = fma(s, st.b0, (*t).c12_0); (*t).c12_1 = fma(s, st.b1, (*t).c12_1);
    s = vec4<f32>(st.a3.y);
    (*t).c13_0 = fma(s, st.b0, (*t).c13_0); (*t).c13_1 = fma(s, st.b1, (*t).c13_1);
    s = vec4<f32>(st.a3.z);
    (*t).c14_0 = fma(s, st.b0, (*t).c14_0); (*t).c14_1 = fma(s, st.b1, (*t).c14_1);
    s = vec4<f32>(st.a3.w);
    (*t).c15_0 = fma(s, st.b0, (*t).c15_0); (*t).c15_1 = fma(s, st.b1, (*t).c15_1);
}

fn tall_products(at: TallAt, t: ptr<function, TallTile>) {
    var s = at.img * p.k * PLANE + at.p0; // element index of B[img, k, p0]
    for (var k = 0u; k < p.k; k++) {
        tall_tile_step(t, tall_step(s, k, at));
        s += PLANE;
    }
}

fn tall_store(at: TallAt, t: ptr<function, TallTile>) {
    let base = at.img * p.m * PLANE + at.p0;
    let count = min(8u, PLANE - at.p0);
    let z = vec4<f32>(0.0);
    plane_store_run(at.row0 + 0u, base, count, (*t).c0_0, (*t).c0_1, z, z);
    plane_store_run(at.row0 + 1u, base, count, (*t).c1_0, (*t).c1_1, z, z);
    plane_store_run(at.row0 + 2u, base, count, (*t).c2_0, (*t).c2_1, z, z);
    plane_store_run(at.row0 + 3u, base, count, (*t).c3_0, (*t).c3_1, z, z);
    plane_store_run(at.row0 + 4u, base, count, (*t).c4_0, (*t).c4_1, z, z);
    plane_store_run(at.row0 + 5u, base, count, (*t).c5_0, (*t).c5_1, z, z);
    plane_store_run(at.row0 + 6u, base, count, (*t).c6_0, (*t).c6_1, z, z);
    plane_store_run(at.row0 + 7u, base, count, (*t).c7_0, (*t).c7_1, z, z);
    plane_store_run(at.row0 + 8u, base, count, (*t).c8_0, (*t).c8_1, z, z);
    plane_store_run(at.row0 + 9u, base, count, (*t).c9_0, (*t).c9_1, z, z);
    plane_store_run(at.row0 + 10u, base, count, (*t).c10_0, (*t).c10_1, z, z);
    plane_store_run(at.row0 + 11u, base, count, (*t).c11_0, (*t).c11_1, z, z);
    plane_store_run(at.row0 + 12u, base, count, (*t).c12_0, (*t).c12_1, z, z);
    plane_store_run(at.row0 + 13u, base, count, (*t).c13_0, (*t).c13_1, z, z);
    plane_store_run(at.row0 + 14u, base, count, (*t).c14_0, (*t).c14_1, z, z);
    plane_store_run(at.row0 + 15u, base, count, (*t).c15_0, (*t).c15_1, z, z);
}

@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_planes_tall_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let at = tall_at(wid, lid);
    var t: TallTile;
    tall_products(at, &t);
    if (at.tile >= at.images * at.tiles) { return; }
    tall_store(at, &t);
}

