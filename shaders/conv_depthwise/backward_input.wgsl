// dx[n, c, iy, ix] = Σ_{ky,kx} dy[n, c, oy, ox] · w[c, ky, kx] over oy·s − pad + ky = iy (same for x).
// One thread per input element, packed over (plane, row, column) so small planes fill the
// SIMD lanes (a grid with one row per workgroup left 5 of 6 lanes idle on an 11-pixel row).
// The stride, kernel size and the divisors of the decoding (IN_W, IN_H, CHANNELS) are
// override constants: integer division by a uniform value is scalarised on CPU SIMD, by a
// constant it becomes a multiply and shift.
override STRIDE: u32 = 1u;
override KSIZE: u32 = 3u;
override IN_W: u32 = 1u;
override IN_H: u32 = 1u;

@compute @workgroup_size(WG)
fn backward_input(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                  @builtin(local_invocation_index) lid: u32) {
    let e = linear_index(wid, nwg, lid);
    let row_index = e / IN_W;      // (n·C + c)·H + iy
    let nc = row_index / IN_H;
    if (nc >= p.n * CHANNELS) { return; }
    let ix = e - row_index * IN_W;
    let iy = row_index - nc * IN_H;
    let c = nc % CHANNELS;
    let g0 = nc * p.oh * p.ow;
    var acc = 0.0;
    let ny = iy + p.pad;
    let nx = ix + p.pad;
    // Only taps with ky ≡ ny (mod STRIDE) reach an output row: start there, step by STRIDE.
    for (var ky = ny % STRIDE; ky < KSIZE && ky <= ny; ky += STRIDE) {
        let oy = (ny - ky) / STRIDE;
        if (oy >= p.oh) { continue; }
        let row = g0 + oy * p.ow;
        let w0 = (c * KSIZE + ky) * KSIZE;
        for (var kx = nx % STRIDE; kx < KSIZE && kx <= nx; kx += STRIDE) {
            let ox = (nx - kx) / STRIDE;
            if (ox >= p.ow) { continue; }
            acc += g[row + ox] * wt[w0 + kx];
        }
    }
    if (p.accumulate != 0u) { grad_out[e] = grad_out[e] + acc; } else { grad_out[e] = acc; }
}

// backward_input_texels: the gather for a stride dividing 4 (the stride-2 layers), 4
// consecutive input columns per thread with dy read through a texel mirror. ix0 is a
// multiple of 4, so for each kernel row the outputs that reach ix0 .. ix0 + 3 are one run of
// dy's row, ox0 = ix0 / STRIDE + ox_lead() .. + gather_span(), loaded once from aligned
// texels; with the padding PAD constant, which tap of which output reaches which column is
// constant too (the window index below).
override PAD: u32 = 0u;

// ⌈(PAD − k + 1) / STRIDE⌉ for PAD ≤ k − 1: the first contributing output, relative to ix0 / STRIDE.
fn ox_lead() -> i32 {
    return -i32((KSIZE - 1u - PAD) / STRIDE);
}

fn gather_span() -> u32 {
    return u32(i32((3u + PAD) / STRIDE) - ox_lead() + 1);
}

@compute @workgroup_size(WG)
fn backward_input_texels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                         @builtin(local_invocation_index) lid: u32) {
    let tiles = (IN_W + 3u) / 4u;
    let t = linear_index(wid, nwg, lid);
    let row_index = t / tiles;      // (n·C + c)·H + iy
    let nc = row_index / IN_H;
    if (nc >= p.n * CHANNELS) { return; }
    let ix0 = (t - row_index * tiles) * 4u;
    let iy = row_index - nc * IN_H;
    let c = nc % CHANNELS;
    let g0 = nc * p.oh * p.ow;
    let first = i32(ix0 / STRIDE) + ox_lead();
    var acc = vec4<f32>(0.0);
    // The channel's taps once, from the weight mirror (see texel_taps).
    var taps: array<f32, MAX_FWD_TAPS>;
    texel_taps(c, &taps);
    for (var ky = 0u; ky < KSIZE; ky++) {
        let ny = i32(iy + PAD) - i32(ky);
        if (ny < 0 || ny % i32(STRIDE) != 0 || ny / i32(STRIDE) >= i32(p.oh)) { continue; }
        var win: array<f32, MAX_FWD_WINDOW>;
        texel_window(x_texels, i32(g0 + u32(ny) / STRIDE * p.ow) + first, gather_span(), first, p.ow, &win);
        for (var j = 0u; j < 4u; j++) {
            for (var kx = 0u; kx < KSIZE; kx++) {
                // Column ix0 + j takes tap kx of output (ix0 + j + PAD − kx) / STRIDE when that divides.
                let num = j + PAD + STRIDE * KSIZE - kx; // ≡ ix0 + j + PAD − kx (mod STRIDE), ≥ 0
                if (num % STRIDE == 0u) {
                    acc[j] += win[i32(num / STRIDE) - i32(KSIZE) - ox_lead()] * taps[ky * KSIZE + kx];
                }
            }
        }
    }
    let e = row_index * IN_W + ix0;
    for (var j = 0u; j < 4u; j++) {
        if (ix0 + j < IN_W) {
            if (p.accumulate != 0u) { grad_out[e + j] = grad_out[e + j] + acc[j]; } else { grad_out[e + j] = acc[j]; }
        }
    }
}

