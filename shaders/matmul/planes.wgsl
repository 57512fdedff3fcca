// gemm_planes: C = A·B for a pointwise convolution over a batch of small images without
// transposing them: B is [images, K, PLANE] and C is [images, M, PLANE] (NCHW, PLANE = H·W),
// seen as [K, images·PLANE] and [M, images·PLANE], so the images fill the tiles as if they
// were one wide matrix. A is K-major [K, M] with M a multiple of 4 (vec4 loads, as
// gemm_tiled). Each thread computes 8 rows × 16 columns; the columns' offsets in B and C
// (image, pixel) are found once, before the K loop, and B and C are accessed column by
// column (a group of 4 columns may span two images). Only the scalar views of B, bias and C
// are used (a resource may be bound to one variable per entry point).
// p.n = images·PLANE; bias_mode 0 or 2 (per row); accumulate adds to C.
override PLANE: u32 = 1u;
// gemm_planes_texels: two k steps per loop iteration (see there).
override PLANE_K2: bool = false;

// Offsets of the columns c .. c + 3 (clamped to the last) in a [images, rows, PLANE] tensor.
fn plane_offset(c: u32, rows: u32) -> u32 {
    let col = min(c, p.n - 1u);
    let img = col / PLANE;
    return img * rows * PLANE + (col - img * PLANE);
}

fn plane_offsets(c: u32, rows: u32) -> vec4<u32> {
    return vec4<u32>(plane_offset(c, rows), plane_offset(c + 1u, rows), plane_offset(c + 2u, rows),
                     plane_offset(c + 3u, rows));
}

fn plane_b(o: vec4<u32>, kb: u32) -> vec4<f32> {
    return vec4<f32>(b[o.x + kb], b[o.y + kb], b[o.z + kb], b[o.w + kb]);
}

// Stores one row's 16 columns (four groups of 4 starting at col0) at C offsets o0..o3.
fn plane_store_row(row: u32, col0: u32, o0: vec4<u32>, o1: vec4<u32>, o2: vec4<u32>, o3: vec4<u32>,
                   v0: vec4<f32>, v1: vec4<f32>, v2: vec4<f32>, v3: vec4<f32>) {
    if (row >= p.m) { return; }
    let os = array<vec4<u32>, 4>(o0, o1, o2, o3);
    let vs = array<vec4<f32>, 4>(v0, v1, v2, v3);
    let rb = row * PLANE;
    var add = 0.0;
    if (p.bias_mode == 2u) { add = bias[row]; }
    for (var g = 0u; g < 4u; g++) {
        let col = col0 + 4u * g;
        if (col >= p.n) { return; }
        let o = os[g] + vec4<u32>(rb);
        let r = vs[g] + vec4<f32>(add);
        for (var i = 0u; i < 4u; i++) {
            if (col + i >= p.n) { return; }
            var v = r[i];
            if (p.accumulate != 0u) { v += c[o[i]]; }
            c[o[i]] = act(v);
        }
    }
}

@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_planes(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let col0 = (wid.x * TILED_COLS + lid.x) * 16u;
    let row0 = (wid.y * TILED_ROWS + lid.y) * 8u;
    let m4 = p.m / 4u;
    let ra0 = min(row0 / 4u, m4 - 1u);
    let ra1 = min(row0 / 4u + 1u, m4 - 1u);
    let ob0 = plane_offsets(col0, p.k);
    let ob1 = plane_offsets(col0 + 4u, p.k);
    let ob2 = plane_offsets(col0 + 8u, p.k);
    let ob3 = plane_offsets(col0 + 12u, p.k);
    var t: Tile;
    for (var k = 0u; k < p.k; k++) {
        let kb = k * PLANE;
        let b0 = plane_b(ob0, kb);
        let b1 = plane_b(ob1, kb);
        let b2 = plane_b(ob2, kb);
        let b3 = plane_b(ob3, kb);
        let a0 = a4[k * m4 + ra0];
        let a1 = a4[k * m4 + ra1];
        tile_step(&t, a0, a1, b0, b1, b2, b3);
    }
    let oc0 = plane_offsets(col0, p.m);
    let oc1 = plane_offsets(col0 + 4u, p.m);
    let oc2 = plane_offsets(col0 + 8u, p.m);
    let oc3 = plane_offsets(col0 + 12u, p.m);
    plane_store_row(row0, col0, oc0, oc1, oc2, oc3, t.c0_0, t.c0_1, t.c0_2, t.c0_3);
    plane_store_row(row0 + 1u, col0, oc0, oc1, oc2, oc3, t.c1_0, t.c1_1, t.c1_2, t.c1_3);
    plane_store_row(row0 + 2u, col0, oc0, oc1, oc2, oc3, t.c2_0, t.c2_1, t.c2_2, t.c2_3);
    plane_store_row(row0 + 3u, col0, oc0, oc1, oc2, oc3, t.c3_0, t.c3_1, t.c3_2, t.c3_3);
    plane_store_row(row0 + 4u, col0, oc0, oc1, oc2, oc3, t.c4_0, t.c4_1, t.c4_2, t.c4_3);
    plane_store_row(row0 + 5u, col0, oc0, oc1, oc2, oc3, t.c5_0, t.c5_1, t.c5_2, t.c5_3);
    plane_store_row(row0 + 6u, col0, oc0, oc1, oc2, oc3, t.c6_0, t.c6_1, t.c6_2, t.c6_3);
    plane_store_row(row0 + 7u, col0, oc0, oc1, oc2, oc3, t.c7_0, t.c7_1, t.c7_2, t.c7_3);
}

// gemm_planes_texels: gemm_planes with A and B read through texel mirrors. A thread's 16
// columns are 16 consecutive pixels of one image (ceil(PLANE / 16) column tiles per image,
// the last one partial), so each k step needs the 16 consecutive values B[img, k, p0 ..
// p0 + 15]: 5 aligned texels, shifted by the row's misalignment r = (start % 4) into four
// vec4s, instead of 16 scalar loads. Shifted-in values past the plane's end only reach
// columns that are never stored.
fn shifted(lo: vec4<f32>, hi: vec4<f32>, r: u32) -> vec4<f32> {
    let v1 = vec4<f32>(lo.yzw, hi.x);
    let v2 = vec4<f32>(lo.zw, hi.xy);
    let v3 = vec4<f32>(lo.w, hi.xyz);
    return select(select(select(lo, v1, r == 1u), v2, r == 2u), v3, r == 3u);
}

// One k step's operands of gemm_planes_texels: A's two row groups at k, and B's 16 columns
// from element s on (5 aligned texels shifted by s's misalignment).
fn plane_step(s: u32, k: u32, m4: u32, ra0: u32, ra1: u32) -> Step {
    let q = s / 4u;
    let r = s % 4u;
    let x0 = b_texel(q);
    let x1 = b_texel(q + 1u);
    let x2 = b_texel(q + 2u);
    let x3 = b_texel(q + 3u);
    let x4 = b_texel(q + 4u);
    return Step(a_texel(k * m4 + ra0), a_texel(k * m4 + ra1), shifted(x0, x1, r), shifted(x1, x2, r),
                shifted(x2, x3, r), shifted(x3, x4, r));
}

// Two k steps of the tile, each accumulator written once (tile_step's order over k).
fn tile_step2(t: ptr<function, Tile>, s0: Step, s1: Step) {
    (*t).c0_0 = fma(vec4(s1.a0.x), s1.b0, fma(vec4(s0.a0.x), s0.b0, (*t).c0_0));
    (*t).c0_1 = fma(vec4(s1.a0.x), s1.b1, fma(vec4(s0.a0.x), s0.b1, (*t).c0_1));
    (*t).c0_2 = fma(vec4(s1.a0.x), s1.b2, fma(vec4(s0.a0.x), s0.b2, (*t).c0_2));
    (*t).c0_3 = fma(vec4(s1.a0.x), s1.b3, fma(vec4(s0.a0.x), s0.b3, (*t).c0_3));
    (*t).c1_0 = fma(vec4(s1.a0.y), s1.b0, fma(vec4(s0.a0.y), s0.b0, (*t).c1_0));
    (*t).c1_1 = fma(vec4(s1.a0.y), s1.b1, fma(vec4(s0.a0.y), s0.b1, (*t).c1_1));
    (*t).c1_2 = fma(vec4(s1.a0.y), s1.b2, fma(vec4(s0.a0.y), s0.b2, (*t).c1_2));
    (*t).c1_3 = fma(vec4(s1.a0.y), s1.b3, fma(vec4(s0.a0.y), s0.b3, (*t).c1_3));
    (*t).c2_0 = fma(vec4(s1.a0.z), s1.b0, fma(vec4(s0.a0.z), s0.b0, (*t).c2_0));
    (*t).c2_1 = fma(vec4(s1.a0.z), s1.b1, fma(vec4(s0.a0.z), s0.b1, (*t).c2_1));
    (*t).c2_2 = fma(vec4(s1.a0.z), s1.b2, fma(vec4(s0.a0.z), s0.b2, (*t).c2_2));
    (*t).c2_3 = fma(vec4(s1.a0.z), s1.b3, fma(vec4(s0.a0.z), s0.b3, (*t).c2_3));
    (*t).c3_0 = fma(vec4(s1.a0.w), s1.b0, fma(vec4(s0.a0.w), s0.b0, (*t).c3_0));
    (*t).c3_1 = fma(vec4(s1.a0.w), s1.b1, fma(vec4(s0.a0.w), s0.b1, (*t).c3_1));
    (*t).c3_2 = fma(vec4(s1.a0.w), s1.b2, fma(vec4(s0.a0.w), s0.b2, (*t).c3_2));
    (*t).c3_3 = fma(vec4(s1.a0.w), s1.b3, fma(vec4(s0.a0.w), s0.b3, (*t).c3_3));
    (*t).c4_0 = fma(vec4(s1.a1.x), s1.b0, fma(vec4(s0.a1.x), s0.b0, (*t).c4_0));
    (*t).c4_1 = fma(vec4(s1.a1.x), s1.b1, fma(vec4(s0.a1.x), s0.b1, (*t).c4_1));
    (*t).c4_2 = fma(vec4(s1.a1.x), s1.b2, fma(vec4(s0.a1.x), s0.b2, (*t).c4_2));
    (*t).c4_3 = fma(vec4(s1.a1.x), s1.b3, fma(vec4(s0.a1.x), s0.b3, (*t).c4_3));
    (*t).c5_0 = fma(vec4(s1.a1.y), s1.b0, fma(vec4(s0.a1.y), s0.b0, (*t).c5_0));
    (*t).c5_1 = fma(vec4(s1.a1.y), s1.b1, fma(vec4(s0.a1.y), s0.b1, (*t).c5_1));
    (*t).c5_2 = fma(vec4(s1.a1.y), s1.b2, fma(vec4(s0.a1.y), s0.b2, (*t).c5_2));
    (*t).c5_3 = fma(vec4(s1.a1.y), s1.b3, fma(vec4(s0.a1.y), s0.b3, (*t).c5_3));
    (*t).c6_0 = fma(vec4(s1.a1.z), s1.b0, fma(vec4(s0.a1.z), s0.b0, (*t).c6_0));
    (*t).c6_1 = fma(vec4(s1.a1.z), s1.b1, fma(vec4(s0.a1.z), s0.b1, (*t).c6_1));
    (*t).c6_2 = fma(vec4(s1.a1.z), s1.b2, fma(vec4(s0.a1.z), s0.b2, (*t).c6_2));
    (*t).c6_3 = fma(vec4(s1.a1.z), s1.b3, fma(vec4(s0.a1.z), s0.b3, (*t).c6_3));
    (*t).c7_0 = fma(vec4(s1.a1.w), s1.b0, fma(vec4(s0.a1.w), s0.b0, (*t).c7_0));
    (*t).c7_1 = fma(vec4(s1.a1.w), s1.b1, fma(vec4(s0.a1.w), s0.b1, (*t).c7_1));
    (*t).c7_2 = fma(vec4(s1.a1.w), s1.b2, fma(vec4(s0.a1.w), s0.b2, (*t).c7_2));
    (*t).c7_3 = fma(vec4(s1.a1.w), s1.b3, fma(vec4(s0.a1.w), s0.b3, (*t).c7_3));
}

// Stores the first `count` (≤ 16) of one row's 16 columns, which start at element `base`.
fn plane_store_run(row: u32, base: u32, count: u32, v0: vec4<f32>, v1: vec4<f32>, v2: vec4<f32>, v3: vec4<f32>) {
    if (row >= p.m) { return; }
    let vs = array<vec4<f32>, 4>(v0, v1, v2, v3);
    var add = 0.0;
    if (p.bias_mode == 2u) { add = bias[row]; }
    let o = base + row * PLANE;
    for (var j = 0u; j < count; j++) {
        var v = vs[j / 4u][j % 4u] + add;
        if (p.accumulate != 0u) { v += c[o + j]; }
        c[o + j] = act(v);
    }
}

// Where a gemm_planes_texels thread's block lies: its column tile (16 pixels of one image),
// image, first pixel and first row, and A's row groups.
struct PlaneTile {
    tile: u32,
    tiles: u32,
    images: u32,
    img: u32,
    p0: u32,
    row0: u32,
    m4: u32,
    ra0: u32,
    ra1: u32,
}

fn plane_tile(wid: vec3<u32>, lid: vec3<u32>) -> PlaneTile {
    var pt: PlaneTile;
    pt.tiles = (PLANE + 15u) / 16u;
    pt.tile = wid.x * TILED_COLS + lid.x;
    pt.images = p.n / PLANE;
    pt.img = min(pt.tile / pt.tiles, pt.images - 1u);
    pt.p0 = (pt.tile % pt.tiles) * 16u;
    pt.row0 = (wid.y * TILED_ROWS + lid.y) * 8u;
    pt.m4 = p.m / 4u;
    pt.ra0 = min(pt.row0 / 4u, pt.m4 - 1u);
    pt.ra1 = min(pt.row0 / 4u + 1u, pt.m4 - 1u);
    return pt;
}

// The k loop of gemm_planes_texels. With PLANE_K2, two k steps per iteration (tile_step2:
// each accumulator written once per two k), 7–10 % faster on planes of 510 pixels and 10 %
// slower on 135 (launcher's choice); gemm_tiled_texels' four (tile_step4) measured 0–20 %
// slower here, the four steps' 20 texels and their shifts spilling.
fn plane_products(pt: PlaneTile, t: ptr<function, Tile>) {
    var s = pt.img * p.k * PLANE + pt.p0; // element index of B[img, k, p0]
    let k2 = select(0u, p.k & ~1u, PLANE_K2);
    for (var k = 0u; k < k2; k += 2u) {
        tile_step2(t, plane_step(s, k, pt.m4, pt.ra0, pt.ra1), plane_step(s + PLANE, k + 1u, pt.m4, pt.ra0, pt.ra1));
        s += 2u * PLANE;
    }
    for (var k = k2; k < p.k; k++) {
        let st = plane_step(s, k, pt.m4, pt.ra0, pt.ra1);
        tile_step(t, st.a0, st.a1, st.b0, st.b1, st.b2, st.b3);
        s += PLANE;
    }
}

fn plane_store(pt: PlaneTile, t: ptr<function, Tile>) {
    let base = pt.img * p.m * PLANE + pt.p0;
    let count = min(16u, PLANE - pt.p0);
    let r = pt.row0;
    plane_store_run(r, base, count, (*t).c0_0, (*t).c0_1, (*t).c0_2, (*t).c0_3);
    plane_store_run(r + 1u, base, count, (*t).c1_0, (*t).c1_1, (*t).c1_2, (*t).c1_3);
    plane_store_run(r + 2u, base, count, (*t).c2_0, (*t).c2_1, (*t).c2_2, (*t).c2_3);
    plane_store_run(r + 3u, base, count, (*t).c3_0, (*t).c3_1, (*t).c3_2, (*t).c3_3);
    plane_store_run(r + 4u, base, count, (*t).c4_0, (*t).c4_1, (*t).c4_2, (*t).c4_3);
    plane_store_run(r + 5u, base, count, (*t).c5_0, (*t).c5_1, (*t).c5_2, (*t).c5_3);
    plane_store_run(r + 6u, base, count, (*t).c6_0, (*t).c6_1, (*t).c6_2, (*t).c6_3);
    plane_store_run(r + 7u, base, count, (*t).c7_0, (*t).c7_1, (*t).c7_2, (*t).c7_3);
}

@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_planes_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let pt = plane_tile(wid, lid);
    var t: Tile;
    plane_products(pt, &t);
    if (pt.tile >= pt.images * pt.tiles) { return; }
    plane_store(pt, &t);
}

// gemm_planes_texels and the statistics (see gemm_tiled_texels_stats): thread column q = the
// column tile, P = images · ⌈PLANE/16⌉.
@compute @workgroup_size(TILED_COLS, TILED_ROWS)
fn gemm_planes_texels_stats(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let pt = plane_tile(wid, lid);
    var t: Tile;
    plane_products(pt, &t);
    if (pt.tile >= pt.images * pt.tiles) { return; }
    plane_store(pt, &t);
    tile_stats(pt.row0, pt.p0, PLANE, pt.tile, pt.images * pt.tiles, &t);
}
