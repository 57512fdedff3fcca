
// ---- lib/activation.wgsl: shared by the GEMM and convolution families (appended) ----

// ACT: an activation applied to every stored output (inference's convolution + activation,
// one pass over the activations fewer): 0 none, 1 ReLU, 2 hard-swish x·relu6(x + 3)/6, the
// codes of batchnorm.wgsl's ACT_* (FusedActivation in src/ops/elementwise.rs).
override ACT: u32 = 0u;

fn act(v: f32) -> f32 {
    if (ACT == 1u) { return max(v, 0.0); }
    if (ACT == 2u) { return v * clamp(v + 3.0, 0.0, 6.0) / 6.0; }
    return v;
}
