
// ---- lib/index.wgsl: shared by the element-wise families (appended by their launchers) ----

// The flat index of an invocation in a grid of WG-wide workgroups laid out 2-D (x fastest), so
// that grids past 65 535 workgroups along x stay addressable. Needs the including shader's
// `override WG`.
fn linear_index(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.y * nwg.x + wid.x) * WG + lid;
}
