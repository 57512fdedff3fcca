//! GPU runtime: device and queue, buffer pool, pipeline cache, command recorder, readback.
//!
//! This layer knows nothing of tensors' meaning, models or poses.

mod adapter;
mod dispatch;
mod kernels;
mod pipelines;
mod pool;
mod profile;
mod readback;
mod recorder;
pub mod texels;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

pub use adapter::{
    list_adapters, parse_bytes, AdapterSummary, GpuOptions, ADAPTER_ENV, INSTALL_HINT, MEMORY_LIMIT_ENV,
};
pub use kernels::{
    Access, KernelParams, KernelSpec, Override, OverrideDecl, OverrideValue, ParamField, ParamScalar, Scalar,
    ShaderFamily, WG,
};
pub use pool::{size_class, BufferKind, PoolStats};
pub use profile::ProfileKeys;
pub use readback::PendingRead;
pub use recorder::RecorderStats;

pub(crate) use pool::PooledBuffer;

use crate::error::{Error, Result};
use pipelines::{pop_scope, PipelineCache};
use pool::BufferPool;
use profile::KernelProfile;
use recorder::Recorder;

/// A fault reported by wgpu outside an error scope, kept until the next submit or wait.
#[derive(Clone, Debug)]
enum Fault {
    DeviceLost(String),
    Uncaptured(String),
}

/// A storage-buffer range bound to one kernel binding.
#[derive(Clone, Copy, Debug)]
pub struct Binding<'a> {
    pub buffer: &'a wgpu::Buffer,
    pub offset: u64,
    pub size: u64,
}

/// A resource bound to one kernel binding: a storage-buffer range or a texture view.
#[derive(Clone, Copy, Debug)]
pub enum Bound<'a> {
    Buffer(Binding<'a>),
    Texture(&'a wgpu::TextureView),
}

/// Largest workgroup count per dispatch dimension that WebGPU guarantees.
const PORTABLE_MAX_WORKGROUPS: u32 = 65_535;

/// Splits `groups` workgroups into an (x, y) grid within the per-dimension limit.
/// Shaders rebuild the linear index as `gid.x + gid.y * num_workgroups.x * WG`
/// and skip indices past their element count.
pub fn grid(groups: u32) -> (u32, u32, u32) {
    let groups = groups.max(1);
    if groups <= PORTABLE_MAX_WORKGROUPS {
        (groups, 1, 1)
    } else {
        let y = groups.div_ceil(PORTABLE_MAX_WORKGROUPS);
        (groups.div_ceil(y), y, 1)
    }
}

struct GpuInner {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter_info: Option<wgpu::AdapterInfo>,
    limits: wgpu::Limits,
    features: wgpu::Features,
    pool: Arc<Mutex<BufferPool>>,
    pipelines: Mutex<PipelineCache>,
    recorder: Mutex<Recorder>,
    next_tensor_id: AtomicU64,
    poison_outputs: AtomicBool,
    /// Whether the device can mirror buffers into read-only storage textures, and whether
    /// kernels with a texel variant use it (see `texels`).
    texels_supported: bool,
    texels_on: AtomicBool,
    /// The memory a training run may use (`GpuOptions::memory_limit`).
    memory_limit: Option<u64>,
    /// Pointwise GEMMs write the batch-norm statistics of their output (`ops::matmul::stats`).
    gemm_statistics_on: AtomicBool,
    /// Per-kernel synchronised timings while profiling (`None` when off).
    profile: Mutex<Option<KernelProfile>>,
    profile_keys: Mutex<ProfileKeys>,
    /// Uncaptured errors and device loss of a device we created ourselves.
    fault: Arc<Mutex<Option<Fault>>>,
}

/// The GPU context: device, queue, limits, and the engine's pool, cache and recorder.
/// Cloning is cheap and shares everything.
#[derive(Clone)]
pub struct Gpu {
    inner: Arc<GpuInner>,
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Gpu({})", self.describe())
    }
}

impl Gpu {
    /// Opens the preferred adapter headlessly (see [`GpuOptions`]).
    pub fn new() -> Result<Gpu> {
        Gpu::with_options(&GpuOptions::default())
    }

    /// Opens an adapter with explicit options.
    pub fn with_options(options: &GpuOptions) -> Result<Gpu> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let adapter = adapter::select_adapter(&instance, options)?;
        let info = adapter.get_info();
        let features = adapter::wanted_features(&adapter, options.portable_limits);
        let limits = adapter::wanted_limits(&adapter, options.portable_limits);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("relmobnet"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::Device(format!("{} ({}): {e}", info.name, info.driver_info)))?;

        // Our own device: no error may abort the process; record it and report it at the next submit.
        let fault = Arc::new(Mutex::new(None));
        let sink = fault.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut slot = sink.lock().unwrap();
            if slot.is_none() {
                *slot = Some(Fault::Uncaptured(e.to_string()));
            }
        }));
        let lost = fault.clone();
        device.set_device_lost_callback(move |reason, message| {
            let mut slot = lost.lock().unwrap();
            if slot.is_none() {
                *slot = Some(Fault::DeviceLost(format!("device lost ({reason:?}): {message}")));
            }
        });
        let texels = texels::adapter_supports(&adapter);
        let gpu = Gpu::assemble(device, queue, Some(info.clone()), fault, texels, options.memory_limit);
        match options.texels {
            Some(on) => gpu.set_texels(on)?,
            None => gpu.set_texels(texels && texels::default_on(Some(info.device_type)))?,
        }
        Ok(gpu)
    }

    /// Runs the engine on a host application's device and queue. Nothing global is touched:
    /// the host's uncaptured-error handler stays as it is, and the engine's own errors are
    /// caught with error scopes. Limits and features are read from the device.
    /// Texel mirrors stay off (`gpu::texels`: a software-adapter optimisation, and the host
    /// adapter's format support is unknown here).
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue) -> Gpu {
        Gpu::assemble(device, queue, None, Arc::new(Mutex::new(None)), false, None)
    }

    fn assemble(
        device: wgpu::Device,
        queue: wgpu::Queue,
        adapter_info: Option<wgpu::AdapterInfo>,
        fault: Arc<Mutex<Option<Fault>>>,
        texels_supported: bool,
        memory_limit: Option<u64>,
    ) -> Gpu {
        let limits = device.limits();
        let features = device.features();
        let align = limits.min_uniform_buffer_offset_alignment as u64;
        Gpu {
            inner: Arc::new(GpuInner {
                pool: Arc::new(Mutex::new(BufferPool::new(device.clone()))),
                pipelines: Mutex::new(PipelineCache::default()),
                recorder: Mutex::new(Recorder::new(align)),
                device,
                queue,
                adapter_info,
                limits,
                features,
                next_tensor_id: AtomicU64::new(1),
                poison_outputs: AtomicBool::new(false),
                texels_supported,
                texels_on: AtomicBool::new(false),
                memory_limit,
                gemm_statistics_on: AtomicBool::new(true),
                profile: Mutex::new(None),
                profile_keys: Mutex::new(ProfileKeys::Kernel),
                fault,
            }),
        }
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.inner.device
    }

    /// Identifies this context among others in the process (tensor ids are per context).
    pub(crate) fn context_id(&self) -> usize {
        Arc::as_ptr(&self.inner) as usize
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.inner.queue
    }

    pub fn limits(&self) -> &wgpu::Limits {
        &self.inner.limits
    }

    pub fn features(&self) -> wgpu::Features {
        self.inner.features
    }

    /// Adapter information when the engine opened the device itself.
    pub fn adapter_info(&self) -> Option<&wgpu::AdapterInfo> {
        self.inner.adapter_info.as_ref()
    }

    /// "name (backend, driver driver_info)", or "host device" for [`Gpu::from_device`].
    pub fn describe(&self) -> String {
        match &self.inner.adapter_info {
            Some(i) => format!("{} ({:?}, {} {})", i.name, i.backend, i.driver, i.driver_info),
            None => "host-provided device".to_string(),
        }
    }

    /// Same context? (Tensors of two devices cannot meet in one op.)
    pub fn same(&self, other: &Gpu) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner)
    }

    pub(crate) fn next_tensor_id(&self) -> u64 {
        self.inner.next_tensor_id.fetch_add(1, Ordering::Relaxed)
    }

    /// Testing aid: when on, every kernel output buffer is filled with NaN before the kernel
    /// runs, so an element the kernel forgets to write shows up as NaN.
    pub fn set_poison_outputs(&self, on: bool) {
        self.inner.poison_outputs.store(on, Ordering::Relaxed);
    }

    pub fn poison_outputs(&self) -> bool {
        self.inner.poison_outputs.load(Ordering::Relaxed)
    }

    /// Whether kernels with a texel variant read their inputs through texel mirrors
    /// (on by default for CPU adapters that support them; see `gpu::texels`).
    pub fn texels(&self) -> bool {
        self.inner.texels_on.load(Ordering::Relaxed)
    }

    /// The cap on a training run's memory the options gave (`GpuOptions::memory_limit`).
    pub fn memory_limit(&self) -> Option<u64> {
        self.inner.memory_limit
    }

    /// Turns texel mirrors on or off (benchmarks compare the two); an error where the
    /// device cannot read `rgba32float` storage textures.
    pub fn set_texels(&self, on: bool) -> Result<()> {
        if on && !self.inner.texels_supported {
            return Err(Error::InvalidArgument(format!(
                "{} cannot read rgba32float storage textures: texel mirrors are unavailable",
                self.describe()
            )));
        }
        self.inner.texels_on.store(on, Ordering::Relaxed);
        Ok(())
    }

    /// Whether a training-mode batch norm after a pointwise convolution takes its statistics
    /// from the convolution's GEMM (`ops::matmul::stats`, where a statistics kernel applies)
    /// instead of a pass over the activations; on by default.
    pub fn gemm_statistics(&self) -> bool {
        self.inner.gemm_statistics_on.load(Ordering::Relaxed)
    }

    /// Turns the statistics from the GEMM on or off (tests and benchmarks compare the two).
    pub fn set_gemm_statistics(&self, on: bool) {
        self.inner.gemm_statistics_on.store(on, Ordering::Relaxed);
    }

    /// Whether the device can mirror `b` (16-byte aligned, within the texture height
    /// limit); kernels with a texel variant check this before choosing it.
    pub fn texels_fit(&self, b: &Binding<'_>) -> bool {
        let rows = |b: Binding<'_>| texels::rows_for(b.size) as u32;
        // Mirrors grow to a power of two of rows: stay within the limit after rounding.
        let max = self.inner.limits.max_texture_dimension_2d;
        self.inner.texels_supported && texels::padded(b).is_some_and(|b| rows(b).next_power_of_two() <= max)
    }

    pub fn pool_stats(&self) -> PoolStats {
        self.inner.pool.lock().unwrap().stats()
    }

    pub fn recorder_stats(&self) -> RecorderStats {
        self.inner.recorder.lock().unwrap().stats
    }

    /// Pipelines compiled so far.
    pub fn pipelines_compiled(&self) -> u64 {
        self.inner.pipelines.lock().unwrap().compiled
    }

    /// Frees the pool's idle buffers.
    pub fn trim_pool(&self) {
        self.inner.pool.lock().unwrap().trim();
    }

    pub(crate) fn alloc(&self, kind: BufferKind, bytes: u64) -> Result<PooledBuffer> {
        let max = self.inner.limits.max_buffer_size;
        if bytes > max {
            return Err(Error::Limit(format!(
                "a buffer of {bytes} bytes exceeds max_buffer_size = {max} of {}; use a smaller batch or input size",
                self.describe()
            )));
        }
        Ok(PooledBuffer::new(&self.inner.pool, kind, bytes))
    }

    fn check_fault(&self) -> Result<()> {
        match self.inner.fault.lock().unwrap().take() {
            Some(Fault::DeviceLost(msg)) => Err(Error::DeviceLost(format!("{msg} on {}", self.describe()))),
            Some(Fault::Uncaptured(msg)) => Err(Error::Wgpu { context: "an earlier GPU command".into(), message: msg }),
            None => Ok(()),
        }
    }

    /// Hands the pending commands to the caller instead of submitting them, so a host can
    /// order them among its own work on the same queue. `None` when nothing is pending.
    /// The kernel parameters are uploaded with `queue.write_buffer` and land with the host's
    /// next submit. Call [`Gpu::host_submitted`] once the host has submitted the buffer:
    /// until then upload buffers the commands read are not reused.
    pub fn take_commands(&self) -> Option<wgpu::CommandBuffer> {
        let mut rec = self.inner.recorder.lock().unwrap();
        rec.finish(&self.inner.queue)
    }

    /// Tells the engine that command buffers from [`Gpu::take_commands`] were submitted.
    pub fn host_submitted(&self) {
        let _rec = self.inner.recorder.lock().unwrap();
        self.inner.pool.lock().unwrap().after_submit();
    }

    /// Submits everything recorded so far. Returns the submission index (`None` if nothing
    /// was pending).
    pub fn submit(&self) -> Result<Option<wgpu::SubmissionIndex>> {
        let device = &self.inner.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let index = {
            let mut rec = self.inner.recorder.lock().unwrap();
            let index = match rec.finish(&self.inner.queue) {
                Some(cb) => {
                    rec.stats.submits += 1;
                    Some(self.inner.queue.submit(Some(cb)))
                }
                None => None,
            };
            // Still under the recorder lock, so no command recorded after this submit can
            // read a buffer that this call releases for uploads.
            self.inner.pool.lock().unwrap().after_submit();
            index
        };
        pop_scope(scope, || "submitting recorded commands".to_string())?;
        self.check_fault()?;
        Ok(index)
    }

    /// Whether commands are recorded but not yet submitted.
    pub fn has_pending(&self) -> bool {
        self.inner.recorder.lock().unwrap().has_pending()
    }

    /// Blocks until the given submission (or all work) has finished on the device.
    pub fn wait(&self, index: Option<wgpu::SubmissionIndex>) -> Result<()> {
        if let Err(e) = self.inner.device.poll(wgpu::PollType::Wait { submission_index: index, timeout: None }) {
            // A lost device reports itself through the callback: prefer that message.
            self.check_fault()?;
            return Err(Error::DeviceLost(format!(
                "waiting for the GPU on {}: {e}; the device is unusable (a driver reset, out of memory, or Device::destroy): restart, the last checkpoint is kept",
                self.describe()
            )));
        }
        self.check_fault()
    }

    /// Submits pending work and waits for the device to finish it (benchmarks, tests).
    pub fn synchronize(&self) -> Result<()> {
        let index = self.submit()?;
        self.wait(index)
    }

    /// Uploads bytes into a buffer. Safe only for a buffer that no pending command uses
    /// (the write lands before every command of the next submit); pooled uploads guarantee it.
    pub(crate) fn write_bytes(&self, buffer: &wgpu::Buffer, offset: u64, data: &[u8]) {
        self.inner.queue.write_buffer(buffer, offset, data);
    }
}
