//! GEMM (naive and register-tiled) and `matmul` with backward; `linear` is in ops::linear.

pub mod linear;
pub mod nchw;
pub mod stats;

use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::gpu::{KernelSpec, ShaderFamily};
use crate::ops::elementwise::FusedActivation;
use crate::ops::output::{write_or_accumulate, Fresh};
use crate::ops::{R, RW, T};
use crate::tensor::{expect_shape, Tensor};

pub static FAMILY: ShaderFamily = crate::shader_family!(
    "matmul",
    concat!(
        // The family's source, split by job (shaders/matmul/), then the shared snippet.
        include_str!("../../../shaders/matmul/gemm.wgsl"),
        include_str!("../../../shaders/matmul/tiled.wgsl"),
        include_str!("../../../shaders/matmul/nt_dot.wgsl"),
        include_str!("../../../shaders/matmul/planes.wgsl"),
        include_str!("../../../shaders/matmul/planes_tall.wgsl"),
        include_str!("../../../shaders/lib/activation.wgsl")
    ),
    Params,
    [ov::PLANE4, ov::TILED_COLS, ov::TILED_ROWS, ov::PLANE, ov::PLANE_K2, ov::NT_K2, ov::TRANS_A, ov::TRANS_B, ov::ACT]
);

/// The family's override constants.
pub mod ov {
    use crate::gpu::Override;
    pub const PLANE4: Override<u32> = Override::<u32>::new("PLANE4");
    pub const TILED_COLS: Override<u32> = Override::<u32>::new("TILED_COLS");
    pub const TILED_ROWS: Override<u32> = Override::<u32>::new("TILED_ROWS");
    pub const PLANE: Override<u32> = Override::<u32>::new("PLANE");
    pub const PLANE_K2: Override<bool> = Override::<bool>::new("PLANE_K2");
    pub const NT_K2: Override<bool> = Override::<bool>::new("NT_K2");
    pub const TRANS_A: Override<bool> = Override::<bool>::new("TRANS_A");
    pub const TRANS_B: Override<bool> = Override::<bool>::new("TRANS_B");
    pub const ACT: Override<u32> = Override::<u32>::new("ACT");
}

crate::kernel_params! {
    /// Mirrors `Params` in shaders/matmul/gemm.wgsl.
    pub struct Params {
        pub m: u32,
        pub n: u32,
        pub k: u32,
        pub batch: u32,
        pub a_batch_stride: u32,
        pub b_batch_stride: u32,
        pub c_batch_stride: u32,
        pub accumulate: u32,
        pub bias_mode: u32,
        pub sum_batches: u32,
        pub chunk: u32,
        pub _pad: u32,
    }
}

pub const GEMM_NAIVE: KernelSpec = KernelSpec::new(&FAMILY, "gemm_naive", &[R, R, R, RW]);
pub const GEMM_TILED_SCALAR: KernelSpec = KernelSpec::new(&FAMILY, "gemm_tiled_scalar", &[R, R, R, RW]);
pub const GEMM_TILED_VEC4: KernelSpec = KernelSpec::new(&FAMILY, "gemm_tiled", &[R, R, R, RW]);
pub const GEMM_NT_DOT: KernelSpec = KernelSpec::new(&FAMILY, "gemm_nt_dot", &[R, R, R, RW]);
pub const GEMM_PLANES: KernelSpec = KernelSpec::new(&FAMILY, "gemm_planes", &[R, R, R, RW]);
pub const GEMM_TILED_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "gemm_tiled_texels", &[T, T, R, RW]);
pub const GEMM_NT_DOT_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "gemm_nt_dot_texels", &[T, T, R, RW]);
pub const GEMM_PLANES_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "gemm_planes_texels", &[T, T, R, RW]);
pub const GEMM_PLANES_TALL_TEXELS: KernelSpec = KernelSpec::new(&FAMILY, "gemm_planes_tall_texels", &[T, T, R, RW]);

/// Whether a vec4 kernel reads A and B through texel mirrors (`gpu::texels`): where the
/// device has them on and both operands fit, unless `which` says otherwise.
pub(crate) fn use_texels(a: &Tensor, b: &Tensor, which: GemmKernel) -> bool {
    let gpu = a.gpu();
    let fits = |t: &Tensor| gpu.texels_fit(&t.binding());
    match which {
        GemmKernel::TiledTexels => true,
        GemmKernel::Tiled => gpu.texels() && fits(a) && fits(b),
        _ => false,
    }
}

pub(crate) fn vec4_spec(a: &Tensor, b: &Tensor, which: GemmKernel) -> &'static KernelSpec {
    if use_texels(a, b, which) {
        &GEMM_TILED_TEXELS
    } else {
        &GEMM_TILED_VEC4
    }
}

/// Thread columns and rows of a 64-thread vec4 GEMM workgroup for `m` output rows and
/// `col_tiles` thread tiles of 16 columns: each thread computes 8 rows × 16 columns, and the
/// shape (8 thread rows and 8 columns, or 4 × 16, 2 × 32, 1 × 64) is the one that launches
/// the fewest threads, clamped rows and columns included (ties: more thread rows). M = 80
/// on 8 thread rows would compute 128 rows, 48 of them discarded; on 2 it computes 80.
pub(crate) fn tile_shape(m: usize, col_tiles: usize) -> (usize, usize) {
    let rows = [8, 4, 2, 1].into_iter().min_by_key(|&r| threads_launched(m, col_tiles, (64 / r, r))).unwrap_or(8);
    (64 / rows, rows)
}

/// Workgroups along the columns and the rows for `m` rows and `col_tiles` column tiles with
/// the (cols, rows) shape.
pub(crate) fn tiled_groups(m: usize, col_tiles: usize, (cols, rows): (usize, usize)) -> (usize, usize) {
    (col_tiles.div_ceil(cols), m.div_ceil(8 * rows))
}

/// Threads a (cols, rows) workgroup shape launches, clamped rows and columns included.
fn threads_launched(m: usize, col_tiles: usize, shape: (usize, usize)) -> usize {
    let (x, y) = tiled_groups(m, col_tiles, shape);
    x * y * 64
}

#[cfg(test)]
mod tile_shape_tests {
    use super::tile_shape;

    /// Threads a dispatch of this shape launches, counted without `tiled_groups`: workgroups
    /// are added along each axis until they cover the rows (8 a thread row) and the column
    /// tiles, each workgroup 64 threads.
    fn counted(m: usize, col_tiles: usize, (cols, rows): (usize, usize)) -> usize {
        let covering = |need: usize, per_group: usize| {
            let (mut groups, mut covered) = (0, 0);
            while covered < need {
                groups += 1;
                covered += per_group;
            }
            groups
        };
        covering(m, 8 * rows) * covering(col_tiles, cols) * cols * rows
    }

    #[test]
    fn the_shape_launches_the_fewest_threads_ties_going_to_more_rows() {
        // The shapes the kernel tests rely on (kernels_tests/matmul/mod.rs SHAPES).
        assert_eq!(tile_shape(24, 3), (8, 8));
        assert_eq!(tile_shape(68, 9), (16, 4));
        assert_eq!(tile_shape(16, 65), (32, 2));
        assert_eq!(tile_shape(40, 125), (64, 1));
        // The model's short M: 80 rows on 2 thread rows (16 per workgroup), not 128 on 8.
        assert_eq!(tile_shape(80, 1020), (32, 2));
        let shapes = [(8, 8), (16, 4), (32, 2), (64, 1)];
        for m in 1..=1024 {
            for col_tiles in [1, 2, 7, 9, 64, 255, 1021] {
                let fewest = shapes.iter().map(|&s| counted(m, col_tiles, s)).min().unwrap();
                // The first shape (most thread rows) that launches the fewest.
                let expected = *shapes.iter().find(|&&s| counted(m, col_tiles, s) == fewest).unwrap();
                assert_eq!(tile_shape(m, col_tiles), expected, "m {m}, {col_tiles} column tiles");
            }
        }
    }
}

#[doc(hidden)]
/// Which GEMM kernel to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum GemmKernel {
    /// One thread per output: the baseline.
    Naive,
    /// Register tiles: the vec4 kernel (8×16 per thread) when the layout allows it (see
    /// [`Gemm::vec4_compatible`]), else the scalar-load kernel (8×8 per thread).
    #[default]
    Tiled,
    /// Always the scalar-load tiled kernel (tests and benchmarks).
    TiledScalar,
    /// The vec4 kernel reading storage buffers, never texel mirrors (tests, benchmarks).
    TiledBuffers,
    /// The vec4 kernel reading A and B through texel mirrors; an error where the layout or
    /// the device does not allow it (tests, benchmarks).
    TiledTexels,
}

/// Where the bias goes.
#[derive(Clone, Copy, Debug)]
pub enum Bias<'a> {
    None,
    /// One value per output column (linear layers).
    PerColumn(&'a Tensor),
    /// One value per output row (convolutions: one per output channel).
    PerRow(&'a Tensor),
}

/// A batched GEMM problem; see shaders/matmul/gemm.wgsl for the layout conventions.
#[derive(Clone, Copy, Debug)]
pub struct Gemm {
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub batch: usize,
    pub trans_a: bool,
    pub trans_b: bool,
    pub a_batch_stride: usize,
    pub b_batch_stride: usize,
    pub c_batch_stride: usize,
    /// C = Σ_b op(A\[b\])·op(B\[b\]) into a single C (not supported by the vec4 kernel, which
    /// then falls back to the scalar-tiled one).
    pub sum_batches: bool,
    /// Applied to every stored value (not with `accumulate`): [`Gemm::with_activation`].
    pub act: FusedActivation,
}

impl Gemm {
    /// A single (unbatched) product of op(A) [m, k] and op(B) [k, n].
    pub fn new(m: usize, n: usize, k: usize, trans_a: bool, trans_b: bool) -> Gemm {
        Gemm {
            m,
            n,
            k,
            batch: 1,
            trans_a,
            trans_b,
            a_batch_stride: 0,
            b_batch_stride: 0,
            c_batch_stride: m * n,
            sum_batches: false,
            act: FusedActivation::None,
        }
    }

    /// The same product with `act` applied to every value it stores.
    pub fn with_activation(self, act: FusedActivation) -> Gemm {
        Gemm { act, ..self }
    }

    /// Whether the vec4 kernel applies: A stored K-major ([K, M]), B stored [K, N], every row
    /// and batch start on a 16-byte boundary.
    pub fn vec4_compatible(&self, a: &Tensor, b: &Tensor, c: &Tensor) -> bool {
        let aligned = |t: &Tensor| t.buffer().1.is_multiple_of(16);
        self.trans_a
            && !self.trans_b
            && !self.sum_batches
            && self.m.is_multiple_of(4)
            && self.n.is_multiple_of(4)
            && self.a_batch_stride.is_multiple_of(4)
            && self.b_batch_stride.is_multiple_of(4)
            && self.c_batch_stride.is_multiple_of(4)
            && aligned(a)
            && aligned(b)
            && aligned(c)
    }

    /// Records C (+)= act(op(A)·op(B) (+ bias)). Element counts are checked against the
    /// strides; an activation with `accumulate` is refused.
    pub fn run(
        &self,
        a: &Tensor,
        b: &Tensor,
        bias: Bias<'_>,
        c: &Tensor,
        accumulate: bool,
        which: GemmKernel,
    ) -> Result<()> {
        let act = self.act;
        refuse_act_with_accumulate("gemm", act, accumulate)?;
        let need = |stride: usize, per: usize| {
            if self.batch == 0 {
                0
            } else {
                (self.batch - 1) * stride + per
            }
        };
        for (name, t, n) in [
            ("A", a, need(self.a_batch_stride, self.m * self.k)),
            ("B", b, need(self.b_batch_stride, self.k * self.n)),
            ("C", c, if self.sum_batches { self.m * self.n } else { need(self.c_batch_stride, self.m * self.n) }),
        ] {
            if t.numel() < n {
                return Err(Error::shape(
                    "gemm",
                    format!("{name} has shape {} ({} elements), the product needs {n}", t.shape(), t.numel()),
                ));
            }
        }
        let (bias_mode, bias_t) = match bias {
            Bias::None => (0, a),
            Bias::PerColumn(t) => {
                expect_shape("gemm", "bias", t, &[self.n])?;
                (1, t)
            }
            Bias::PerRow(t) => {
                expect_shape("gemm", "bias", t, &[self.m])?;
                (2, t)
            }
        };
        if self.m == 0 || self.n == 0 || self.batch == 0 {
            return Ok(());
        }
        let max_u32 = u32::MAX as usize;
        if [a.numel(), b.numel(), c.numel()].iter().any(|&n| n > max_u32) {
            return Err(Error::Limit("gemm: operands above 2^32 elements are not supported".into()));
        }
        let params = Params {
            m: self.m as u32,
            n: self.n as u32,
            k: self.k as u32,
            batch: self.batch as u32,
            a_batch_stride: self.a_batch_stride as u32,
            b_batch_stride: self.b_batch_stride as u32,
            c_batch_stride: self.c_batch_stride as u32,
            accumulate: accumulate as u32,
            bias_mode,
            sum_batches: self.sum_batches as u32,
            chunk: 0,
            _pad: 0,
        };
        let transposes = [ov::TRANS_A.set(self.trans_a), ov::TRANS_B.set(self.trans_b), ov::ACT.set(act as usize)];
        let batch = if self.sum_batches { 1 } else { self.batch as u32 };
        let vec4 = matches!(which, GemmKernel::Tiled | GemmKernel::TiledBuffers | GemmKernel::TiledTexels)
            && self.vec4_compatible(a, b, c);
        if which == GemmKernel::TiledTexels && !vec4 {
            return Err(Error::InvalidArgument("gemm: texel loads need the vec4 kernel's layout".into()));
        }
        let bindings = [a.binding(), b.binding(), bias_t.binding(), c.binding()];
        let gpu = a.gpu();
        if vec4 {
            let col_tiles = self.n.div_ceil(16);
            let (cols, rows) = tile_shape(self.m, col_tiles);
            let overrides = [ov::TILED_COLS.set(cols), ov::TILED_ROWS.set(rows), ov::ACT.set(act as usize)];
            let (gx, gy) = tiled_groups(self.m, col_tiles, (cols, rows));
            let groups = (gx as u32, gy as u32, batch);
            return gpu.dispatch(vec4_spec(a, b, which), &overrides, &params, &bindings, groups);
        }
        let (spec, groups) = match which {
            GemmKernel::Naive => (GEMM_NAIVE, (self.n.div_ceil(64) as u32, self.m as u32, batch)),
            _ => (GEMM_TILED_SCALAR, (self.n.div_ceil(64) as u32, self.m.div_ceil(64) as u32, batch)),
        };
        gpu.dispatch(&spec, &transposes, &params, &bindings, groups)
    }
}

/// An activation on a sum into existing values would not be the activation of the result.
pub(crate) fn refuse_act_with_accumulate(op: &str, act: FusedActivation, accumulate: bool) -> Result<()> {
    if accumulate && act != FusedActivation::None {
        return Err(Error::InvalidArgument(format!("{op}: a fused activation cannot accumulate into C")));
    }
    Ok(())
}

pub(crate) fn dims2(op: &'static str, what: &str, t: &Tensor) -> Result<(usize, usize)> {
    match t.dims() {
        [r, c] => Ok((*r, *c)),
        _ => Err(Error::shape(op, format!("{what} must be a matrix, got shape {}", t.shape()))),
    }
}

/// Writes (or adds) op(A)·op(B) into a fresh tensor or into `into`.
pub(crate) fn product(a: &Tensor, b: &Tensor, g: Gemm, into: Option<&Tensor>) -> Result<Option<Tensor>> {
    write_or_accumulate(into, a.gpu(), [g.m, g.n], Fresh::Uninit, |c, accumulate| {
        g.run(a, b, Bias::None, c, accumulate, GemmKernel::Tiled)
    })
}

struct MatmulBackward;
impl Backward for MatmulBackward {
    fn name(&self) -> &'static str {
        "matmul"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let (a, b) = (&inputs[0], &inputs[1]);
        let (m, k) = (a.dims()[0], a.dims()[1]);
        let n = b.dims()[1];
        // dA [m, k] = g [m, n] · Bᵀ  (B stored [k, n] = [N', K'] of this product: trans_b)
        grads.accumulate_with(a, |into| product(g, b, Gemm::new(m, k, n, false, true), into))?;
        // dB [k, n] = Aᵀ · g  (A stored [m, k] = [K', M']: trans_a)
        grads.accumulate_with(b, |into| product(a, g, Gemm::new(k, n, m, true, false), into))
    }
}

/// Matrix product of a [m, k] and b [k, n].
pub fn matmul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    a.check_same_gpu(b, "matmul")?;
    let (m, k) = dims2("matmul", "left operand", a)?;
    let (k2, n) = dims2("matmul", "right operand", b)?;
    if k != k2 {
        return Err(Error::shape(
            "matmul",
            format!("left operand {} and right operand {} do not chain", a.shape(), b.shape()),
        ));
    }
    let out = product(a, b, Gemm::new(m, n, k, false, false), None)?.unwrap();
    Ok(record(out, &[a, b], || Box::new(MatmulBackward)))
}

/// f64 references.
pub mod reference {
    /// C = op(A)·op(B) for row-major matrices (see shaders/matmul/gemm.wgsl for the layouts).
    pub fn gemm(a: &[f64], b: &[f64], m: usize, n: usize, k: usize, trans_a: bool, trans_b: bool) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0;
                for kk in 0..k {
                    let av = if trans_a { a[kk * m + i] } else { a[i * k + kk] };
                    let bv = if trans_b { b[j * k + kk] } else { b[kk * n + j] };
                    s += av * bv;
                }
                c[i * n + j] = s;
            }
        }
        c
    }

    /// y = x·Wᵀ + b.
    pub fn linear(x: &[f64], w: &[f64], b: Option<&[f64]>, batch: usize, fin: usize, fout: usize) -> Vec<f64> {
        let mut y = gemm(x, w, batch, fout, fin, false, true);
        if let Some(b) = b {
            for r in 0..batch {
                for o in 0..fout {
                    y[r * fout + o] += b[o];
                }
            }
        }
        y
    }
}
