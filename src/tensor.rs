//! Tensor: a contiguous NCHW f32 array on the GPU with a shape and, when it takes part in
//! a gradient computation, an autograd node.

use std::fmt;
use std::sync::Arc;

use crate::autograd::Node;
use crate::error::{Error, Result};
use crate::gpu::{grid, Access, Binding, BufferKind, Gpu, KernelSpec, PooledBuffer, ShaderFamily};

/// Dimensions, outermost first (N, C, H, W for images).
#[derive(Clone, PartialEq, Eq, Hash)]
pub struct Shape(pub Vec<usize>);

impl Shape {
    pub fn new(dims: &[usize]) -> Shape {
        Shape(dims.to_vec())
    }
    pub fn dims(&self) -> &[usize] {
        &self.0
    }
    pub fn rank(&self) -> usize {
        self.0.len()
    }
    pub fn numel(&self) -> usize {
        self.0.iter().product()
    }
    /// Dimension `i`; negative counts from the end.
    pub fn dim(&self, i: isize) -> usize {
        let i = if i < 0 { self.0.len() as isize + i } else { i };
        self.0[i as usize]
    }
}

impl fmt::Debug for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.0)
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.0)
    }
}

impl From<&[usize]> for Shape {
    fn from(d: &[usize]) -> Shape {
        Shape(d.to_vec())
    }
}
impl<const N: usize> From<[usize; N]> for Shape {
    fn from(d: [usize; N]) -> Shape {
        Shape(d.to_vec())
    }
}
impl From<Vec<usize>> for Shape {
    fn from(d: Vec<usize>) -> Shape {
        Shape(d)
    }
}

/// Where a tensor's elements live.
pub(crate) enum Storage {
    /// A buffer on loan from the engine's pool.
    Pooled(PooledBuffer),
    /// A host application's buffer, wrapped in place.
    External { buffer: wgpu::Buffer, offset: u64 },
}

impl Storage {
    fn buffer(&self) -> &wgpu::Buffer {
        match self {
            Storage::Pooled(p) => &p.buffer,
            Storage::External { buffer, .. } => buffer,
        }
    }
    fn offset(&self) -> u64 {
        match self {
            Storage::Pooled(_) => 0,
            Storage::External { offset, .. } => *offset,
        }
    }
}

pub(crate) struct TensorInner {
    pub(crate) id: u64,
    pub(crate) gpu: Gpu,
    pub(crate) storage: Arc<Storage>,
    pub(crate) shape: Shape,
    pub(crate) requires_grad: bool,
    pub(crate) node: Option<Arc<Node>>,
}

/// A GPU tensor. Cloning shares the same elements and autograd identity.
#[derive(Clone)]
pub struct Tensor {
    pub(crate) inner: Arc<TensorInner>,
}

impl fmt::Debug for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Tensor(#{} {}{})", self.inner.id, self.inner.shape, if self.requires_grad() { ", grad" } else { "" })
    }
}

impl Tensor {
    fn assemble(
        gpu: &Gpu,
        storage: Arc<Storage>,
        shape: Shape,
        requires_grad: bool,
        node: Option<Arc<Node>>,
    ) -> Tensor {
        Tensor {
            inner: Arc::new(TensorInner {
                id: gpu.next_tensor_id(),
                gpu: gpu.clone(),
                storage,
                shape,
                requires_grad,
                node,
            }),
        }
    }

    fn pooled(gpu: &Gpu, shape: &Shape, kind: BufferKind) -> Result<Arc<Storage>> {
        let bytes = (shape.numel() as u64 * 4).max(16);
        Ok(Arc::new(Storage::Pooled(gpu.alloc(kind, bytes)?)))
    }

    /// Uploads `data` as a tensor of `shape`.
    pub fn from_slice(gpu: &Gpu, data: &[f32], shape: impl Into<Shape>) -> Result<Tensor> {
        let shape = shape.into();
        if data.len() != shape.numel() {
            return Err(Error::shape(
                "Tensor::from_slice",
                format!("{} values for shape {shape} ({} elements)", data.len(), shape.numel()),
            ));
        }
        let storage = Tensor::pooled(gpu, &shape, BufferKind::Upload)?;
        if !data.is_empty() {
            gpu.write_bytes(storage.buffer(), 0, bytemuck::cast_slice(data));
        }
        Ok(Tensor::assemble(gpu, storage, shape, false, None))
    }

    /// A tensor of `shape` filled with `value` on the GPU.
    pub fn full(gpu: &Gpu, shape: impl Into<Shape>, value: f32) -> Result<Tensor> {
        let t = Tensor::uninit_raw(gpu, shape.into())?;
        fill(&t, value)?;
        Ok(t)
    }

    pub fn zeros(gpu: &Gpu, shape: impl Into<Shape>) -> Result<Tensor> {
        Tensor::full(gpu, shape, 0.0)
    }

    fn uninit_raw(gpu: &Gpu, shape: Shape) -> Result<Tensor> {
        let storage = Tensor::pooled(gpu, &shape, BufferKind::Storage)?;
        Ok(Tensor::assemble(gpu, storage, shape, false, None))
    }

    /// An output buffer for a kernel to write. Its contents are unspecified, or NaN when
    /// the context poisons outputs (tests use that to catch unwritten elements).
    pub(crate) fn uninit(gpu: &Gpu, shape: impl Into<Shape>) -> Result<Tensor> {
        let t = Tensor::uninit_raw(gpu, shape.into())?;
        if gpu.poison_outputs() {
            fill(&t, f32::NAN)?;
        }
        Ok(t)
    }

    /// Wraps a host application's buffer in place (no copy). The buffer needs STORAGE usage
    /// (and COPY_SRC for `to_vec`); `offset` must be a multiple of the device's
    /// `min_storage_buffer_offset_alignment`, and `offset + 4·numel` must fit in the buffer.
    pub fn from_buffer(gpu: &Gpu, buffer: wgpu::Buffer, offset: u64, shape: impl Into<Shape>) -> Result<Tensor> {
        let shape = shape.into();
        if !buffer.usage().contains(wgpu::BufferUsages::STORAGE) {
            return Err(Error::InvalidArgument(format!(
                "Tensor::from_buffer: the buffer has usage {:?}, which lacks STORAGE",
                buffer.usage()
            )));
        }
        let align = gpu.limits().min_storage_buffer_offset_alignment as u64;
        if !offset.is_multiple_of(align) {
            return Err(Error::InvalidArgument(format!(
                "Tensor::from_buffer: offset {offset} is not a multiple of min_storage_buffer_offset_alignment = {align}"
            )));
        }
        let need = offset + shape.numel() as u64 * 4;
        if need > buffer.size() {
            return Err(Error::InvalidArgument(format!(
                "Tensor::from_buffer: shape {shape} needs {} bytes at offset {offset}, but the buffer has {} bytes",
                shape.numel() * 4,
                buffer.size()
            )));
        }
        Ok(Tensor::assemble(gpu, Arc::new(Storage::External { buffer, offset }), shape, false, None))
    }

    /// The wgpu buffer that holds this tensor and the byte offset of its first element.
    pub fn buffer(&self) -> (&wgpu::Buffer, u64) {
        (self.inner.storage.buffer(), self.inner.storage.offset())
    }

    /// The binding of this tensor's elements.
    pub fn binding(&self) -> Binding<'_> {
        Binding {
            buffer: self.inner.storage.buffer(),
            offset: self.inner.storage.offset(),
            size: (self.numel() as u64 * 4).max(4),
        }
    }

    /// Downloads the elements (submits pending work and waits for it).
    pub fn to_vec(&self) -> Result<Vec<f32>> {
        let bytes = self.inner.gpu.read_bytes(
            self.inner.storage.buffer(),
            self.inner.storage.offset(),
            self.numel() as u64 * 4,
        )?;
        Ok(bytemuck::pod_collect_to_vec(&bytes))
    }

    /// Starts downloading the elements without blocking; see [`crate::gpu::PendingRead`].
    pub fn read_async(&self) -> Result<crate::gpu::PendingRead> {
        self.inner.gpu.read_bytes_async(
            self.inner.storage.buffer(),
            self.inner.storage.offset(),
            self.numel() as u64 * 4,
        )
    }

    /// The single value of a one-element tensor.
    pub fn item(&self) -> Result<f32> {
        if self.numel() != 1 {
            return Err(Error::shape("Tensor::item", format!("expected one element, got shape {}", self.shape())));
        }
        Ok(self.to_vec()?[0])
    }

    pub fn gpu(&self) -> &Gpu {
        &self.inner.gpu
    }
    pub fn shape(&self) -> &Shape {
        &self.inner.shape
    }
    pub fn dims(&self) -> &[usize] {
        &self.inner.shape.0
    }
    pub fn numel(&self) -> usize {
        self.inner.shape.numel()
    }
    /// Identity for autograd (clones share it).
    pub fn id(&self) -> u64 {
        self.inner.id
    }

    /// Whether gradients flow to or through this tensor.
    pub fn requires_grad(&self) -> bool {
        self.inner.requires_grad
    }

    /// A leaf that requires gradients (a parameter), sharing these elements.
    pub fn requires_grad_leaf(&self) -> Tensor {
        Tensor::assemble(self.gpu(), self.inner.storage.clone(), self.shape().clone(), true, None)
    }

    /// The same elements, cut off from the graph.
    pub fn detach(&self) -> Tensor {
        Tensor::assemble(self.gpu(), self.inner.storage.clone(), self.shape().clone(), false, None)
    }

    /// Whether this handle is the only one to its elements (no clone, reshape or autograd
    /// node shares them), so writing them in place is seen by no one else.
    pub fn is_sole_owner(&self) -> bool {
        Arc::strong_count(&self.inner) == 1 && Arc::strong_count(&self.inner.storage) == 1
    }

    /// The same elements under another shape with the same element count (no copy).
    /// Gradients flow through unchanged.
    pub fn reshape(&self, shape: impl Into<Shape>) -> Result<Tensor> {
        let shape = shape.into();
        if shape.numel() != self.numel() {
            return Err(Error::shape("reshape", format!("cannot view {} as {shape}", self.shape())));
        }
        let out = Tensor::assemble(self.gpu(), self.inner.storage.clone(), shape, false, None);
        Ok(crate::autograd::record(out, &[self], || Box::new(crate::autograd::ReshapeBackward)))
    }

    pub(crate) fn node(&self) -> Option<&Arc<Node>> {
        self.inner.node.as_ref()
    }

    /// Whether nothing else holds this tensor's elements (so they may be updated in place).
    pub(crate) fn is_exclusive(&self) -> bool {
        Arc::strong_count(&self.inner) == 1 && Arc::strong_count(&self.inner.storage) == 1
    }

    /// Checks that both tensors live on the same context.
    pub(crate) fn check_same_gpu(&self, other: &Tensor, op: &'static str) -> Result<()> {
        if !self.gpu().same(other.gpu()) {
            return Err(Error::InvalidArgument(format!("{op}: tensors from two different GPU contexts")));
        }
        Ok(())
    }

    pub(crate) fn with_node(self, node: Arc<Node>) -> Tensor {
        let inner = Arc::try_unwrap(self.inner).unwrap_or_else(|_| panic!("with_node on a shared tensor"));
        Tensor { inner: Arc::new(TensorInner { requires_grad: true, node: Some(node), ..inner }) }
    }
}

/// Checks that `t` has exactly the dims `want`, naming both shapes otherwise.
pub(crate) fn expect_shape(op: &'static str, what: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    if t.dims() != want {
        return Err(Error::shape(op, format!("{what} has shape {}, expected {:?}", t.shape(), want)));
    }
    Ok(())
}

// The elementwise family's launcher and the three kernels the tensor core itself needs:
// fill (constants, NaN poisoning), in-place accumulation and a plain sum (autograd's
// gradient accumulation). They live here, not in `ops`, so that `tensor` and `autograd`
// depend on nothing above them; `ops::elementwise` builds the differentiable ops on them.

const R: Access = Access::Read;
const RW: Access = Access::ReadWrite;

pub static ELEMENTWISE: ShaderFamily = crate::shader_family!(
    "elementwise",
    include_str!("../shaders/elementwise.wgsl"),
    ElementwiseParams,
    [elementwise_ov::WG, elementwise_ov::PER_THREAD]
);

/// The elementwise family's override constants.
pub mod elementwise_ov {
    use crate::gpu::Override;
    pub use crate::gpu::WG;
    pub const PER_THREAD: Override<u32> = Override::<u32>::new("PER_THREAD");
}

crate::kernel_params! {
    /// Mirrors `ElementwiseParams` in elementwise.wgsl.
    pub struct ElementwiseParams {
        pub n: u32,
        pub accumulate: u32,
        pub alpha: f32,
        pub _pad: u32,
    }
}

pub const fn elementwise_spec(entry: &'static str, storage: &'static [crate::gpu::Access]) -> KernelSpec {
    KernelSpec::new(&ELEMENTWISE, entry, storage)
}

pub const FILL: KernelSpec = elementwise_spec("fill", &[RW]);
pub const ADD_ASSIGN: KernelSpec = elementwise_spec("add_assign", &[R, RW]);
pub const ADD: KernelSpec = elementwise_spec("add", &[R, R, RW]);
pub const ADD4: KernelSpec = elementwise_spec("add4", &[R, R, RW]);

const WG: u32 = 64;

/// Elements per invocation: 1 is the simple kernel, 4 the default (fewer invocations,
/// better SIMD use on lavapipe). Benchmarks compare them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ElementwiseLaunch {
    pub per_thread: u32,
}

impl Default for ElementwiseLaunch {
    fn default() -> Self {
        ElementwiseLaunch { per_thread: 4 }
    }
}

/// Records one elementwise kernel over `n` elements.
pub fn launch_elementwise(
    spec: &KernelSpec,
    tensors: &[&Tensor],
    n: usize,
    accumulate: bool,
    alpha: f32,
    how: ElementwiseLaunch,
) -> Result<()> {
    let gpu = tensors[0].gpu();
    let params = ElementwiseParams { n: n as u32, accumulate: accumulate as u32, alpha, _pad: 0 };
    let bindings: Vec<_> = tensors.iter().map(|t| t.binding()).collect();
    let groups = (n.div_ceil((WG * how.per_thread) as usize)).max(1) as u32;
    gpu.dispatch(
        spec,
        &[elementwise_ov::WG.set(WG), elementwise_ov::PER_THREAD.set(how.per_thread)],
        &params,
        &bindings,
        grid(groups),
    )
}

pub fn same_shape(op: &'static str, a: &Tensor, b: &Tensor) -> Result<()> {
    a.check_same_gpu(b, op)?;
    if a.dims() != b.dims() {
        return Err(Error::shape(op, format!("left operand {} and right operand {} differ", a.shape(), b.shape())));
    }
    Ok(())
}

/// Fills `t` with `value` (no autograd).
pub fn fill(t: &Tensor, value: f32) -> Result<()> {
    launch_elementwise(&FILL, &[t], t.numel(), false, value, ElementwiseLaunch::default())
}

/// `dst += alpha * src` in place (no autograd; used for gradient accumulation).
pub fn axpy_assign(dst: &Tensor, src: &Tensor, alpha: f32) -> Result<()> {
    same_shape("add_assign", dst, src)?;
    launch_elementwise(&ADD_ASSIGN, &[src, dst], dst.numel(), false, alpha, ElementwiseLaunch::default())
}

/// `dst += src` in place.
pub fn add_assign(dst: &Tensor, src: &Tensor) -> Result<()> {
    axpy_assign(dst, src, 1.0)
}

/// `a + b` into a fresh tensor (no autograd).
pub fn add_new(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let out = Tensor::uninit(a.gpu(), a.shape().clone())?;
    add_into(a, b, &out, true)?;
    Ok(out)
}

/// `out = a + b`, four values per access where `vec4` allows it and the sizes and offsets
/// do (`add4`), else the scalar kernel; tests run both.
#[doc(hidden)]
pub fn add_into(a: &Tensor, b: &Tensor, out: &Tensor, vec4: bool) -> Result<()> {
    same_shape("add", a, b)?;
    same_shape("add", a, out)?;
    let aligned = |t: &Tensor| t.buffer().1.is_multiple_of(16);
    let spec = if vec4 && a.numel().is_multiple_of(4) && [a, b, out].iter().all(|t| aligned(t)) { &ADD4 } else { &ADD };
    // add4 takes one vec4 per invocation, so the grid is sized for 4 elements per thread
    // (the scalar kernel then takes its 4 consecutive elements).
    launch_elementwise(spec, &[a, b, out], a.numel(), false, 0.0, ElementwiseLaunch { per_thread: 4 })
}
