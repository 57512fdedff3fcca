//! GPU runtime: device and queue, buffer pool, pipeline cache, command recorder, readback.
//!
//! This layer knows nothing of tensors' meaning, models or poses.

mod adapter;
mod pipelines;
mod pool;
mod recorder;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

pub use adapter::{GpuOptions, ADAPTER_ENV, INSTALL_HINT};
pub use pipelines::{Access, KernelSpec};
pub use pool::{size_class, BufferKind, PoolStats};
pub use recorder::RecorderStats;

pub(crate) use pool::PooledBuffer;

use crate::error::{Error, Result};
use pipelines::{pop_scope, PipelineCache};
use pool::BufferPool;
use recorder::Recorder;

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

type KernelProfile = std::collections::HashMap<String, (f64, usize)>;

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
    /// Per-kernel synchronised timings while profiling (`None` when off).
    profile: Mutex<Option<KernelProfile>>,
    /// Uncaptured errors and device loss of a device we created ourselves.
    fault: Arc<Mutex<Option<String>>>,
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
                *slot = Some(e.to_string());
            }
        }));
        let lost = fault.clone();
        device.set_device_lost_callback(move |reason, message| {
            let mut slot = lost.lock().unwrap();
            if slot.is_none() {
                *slot = Some(format!("device lost ({reason:?}): {message}"));
            }
        });
        Ok(Gpu::assemble(device, queue, Some(info), fault))
    }

    /// Runs the engine on a host application's device and queue. Nothing global is touched:
    /// the host's uncaptured-error handler stays as it is, and the engine's own errors are
    /// caught with error scopes. Limits and features are read from the device.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue) -> Gpu {
        Gpu::assemble(device, queue, None, Arc::new(Mutex::new(None)))
    }

    fn assemble(
        device: wgpu::Device,
        queue: wgpu::Queue,
        adapter_info: Option<wgpu::AdapterInfo>,
        fault: Arc<Mutex<Option<String>>>,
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
                profile: Mutex::new(None),
                fault,
            }),
        }
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.inner.device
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
        if let Some(msg) = self.inner.fault.lock().unwrap().take() {
            if msg.starts_with("device lost") {
                return Err(Error::DeviceLost(format!("{msg} on {}", self.describe())));
            }
            return Err(Error::Wgpu { context: "an earlier GPU command".into(), message: msg });
        }
        Ok(())
    }

    /// Records one dispatch of `spec` into the pending compute pass.
    ///
    /// `params` is the family's `#[repr(C)]` Params struct; `buffers` are bindings 1.. in the
    /// order of `spec.storage`.
    pub fn dispatch<P: bytemuck::Pod>(
        &self,
        spec: &KernelSpec,
        overrides: &[(&'static str, f64)],
        params: &P,
        buffers: &[Binding<'_>],
        workgroups: (u32, u32, u32),
    ) -> Result<()> {
        let bound: Vec<Bound<'_>> = buffers.iter().map(|b| Bound::Buffer(*b)).collect();
        self.dispatch_bound(spec, overrides, params, &bound, workgroups)
    }

    /// [`Gpu::dispatch`] with texture bindings among the resources (in `spec.storage` order).
    pub fn dispatch_bound<P: bytemuck::Pod>(
        &self,
        spec: &KernelSpec,
        overrides: &[(&'static str, f64)],
        params: &P,
        buffers: &[Bound<'_>],
        workgroups: (u32, u32, u32),
    ) -> Result<()> {
        if buffers.len() != spec.storage.len() {
            return Err(Error::InvalidArgument(format!(
                "{}::{} takes {} storage buffers, got {}",
                spec.family,
                spec.entry,
                spec.storage.len(),
                buffers.len()
            )));
        }
        let limits = &self.inner.limits;
        for (bound, access) in buffers.iter().zip(spec.storage) {
            let is_texture = matches!(bound, Bound::Texture(_));
            if is_texture != (*access == Access::Texture) {
                return Err(Error::InvalidArgument(format!(
                    "{}::{}: binding kinds do not match the kernel's table",
                    spec.family, spec.entry
                )));
            }
        }
        for b in buffers.iter().filter_map(|b| if let Bound::Buffer(b) = b { Some(b) } else { None }) {
            if b.size > limits.max_storage_buffer_binding_size {
                return Err(Error::Limit(format!(
                    "{}::{}: a binding of {} bytes exceeds max_storage_buffer_binding_size = {} of {}; \
                     reduce the batch size or the input height",
                    spec.family,
                    spec.entry,
                    b.size,
                    limits.max_storage_buffer_binding_size,
                    self.describe()
                )));
            }
        }
        let maxw = limits.max_compute_workgroups_per_dimension;
        if workgroups.0 > maxw || workgroups.1 > maxw || workgroups.2 > maxw {
            return Err(Error::Limit(format!(
                "{}::{}: dispatch {:?} exceeds max_compute_workgroups_per_dimension = {maxw} of {}",
                spec.family,
                spec.entry,
                workgroups,
                self.describe()
            )));
        }
        if workgroups.0 == 0 || workgroups.1 == 0 || workgroups.2 == 0 {
            return Ok(());
        }
        let device = &self.inner.device;
        let cached = self.inner.pipelines.lock().unwrap().get(device, spec, overrides)?;
        let mut rec = self.inner.recorder.lock().unwrap();
        // Before recording, under the recorder lock: from now until the next submit, freed
        // upload buffers may still be read by pending commands (lock order: recorder, pool).
        self.inner.pool.lock().unwrap().mark_pending();
        let (params_buffer, params_offset) = rec.params.push(&self.inner.pool, bytemuck::bytes_of(params));
        let mut entries = Vec::with_capacity(buffers.len() + 1);
        entries.push(wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &params_buffer,
                offset: params_offset,
                size: wgpu::BufferSize::new(std::mem::size_of::<P>() as u64),
            }),
        });
        for (i, b) in buffers.iter().enumerate() {
            let resource = match b {
                Bound::Buffer(b) => wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: b.buffer,
                    offset: b.offset,
                    size: wgpu::BufferSize::new(b.size.max(4)),
                }),
                Bound::Texture(view) => wgpu::BindingResource::TextureView(view),
            };
            entries.push(wgpu::BindGroupEntry { binding: i as u32 + 1, resource });
        }
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(spec.entry),
            layout: &cached.layout,
            entries: &entries,
        });
        pop_scope(scope, || format!("binding {}::{}", spec.family, spec.entry))?;
        rec.stats.bind_groups_created += 1;
        rec.stats.dispatches += 1;
        rec.last_label = Some((spec.family, spec.entry, workgroups));
        let pass = rec.pass(device);
        pass.set_pipeline(&cached.pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(workgroups.0, workgroups.1, workgroups.2);
        drop(rec);
        if self.inner.profile.lock().unwrap().is_some() {
            // Time this dispatch alone: finish what was queued before it, then it.
            self.time_last_dispatch()?;
        }
        Ok(())
    }

    /// Profiling: the last recorded dispatch is submitted and waited for, its wall time added
    /// to its kernel's entry (the work queued before it was synchronised by the previous
    /// profiled dispatch, so each entry measures one kernel).
    fn time_last_dispatch(&self) -> Result<()> {
        let start = std::time::Instant::now();
        self.synchronize()?;
        let elapsed = start.elapsed().as_secs_f64();
        let mut guard = self.inner.profile.lock().unwrap();
        if let (Some(p), Some(name)) = (guard.as_mut(), self.inner.recorder.lock().unwrap().last_label.take()) {
            // RELMOBNET_PROFILE_GRIDS=1 keys by kernel and workgroup grid (one row per shape).
            let key = if std::env::var_os("RELMOBNET_PROFILE_GRIDS").is_some() {
                format!("{}::{} {:?}", name.0, name.1, name.2)
            } else {
                format!("{}::{}", name.0, name.1)
            };
            let e = p.entry(key).or_insert((0.0, 0));
            e.0 += elapsed;
            e.1 += 1;
        }
        Ok(())
    }

    /// Starts (or stops) per-kernel profiling: every dispatch is then submitted and waited for
    /// on its own, so the totals show where a step's time goes, at the price of the overlap
    /// and batching a normal run has. Stopping returns (kernel, seconds, dispatches), slowest
    /// first.
    pub fn profile_kernels(&self, on: bool) -> Result<Vec<(String, f64, usize)>> {
        self.synchronize()?;
        let old = std::mem::replace(&mut *self.inner.profile.lock().unwrap(), on.then(KernelProfile::new));
        let mut v: Vec<_> = old.unwrap_or_default().into_iter().map(|(k, (t, n))| (k, t, n)).collect();
        v.sort_by(|a, b| b.1.total_cmp(&a.1));
        Ok(v)
    }

    /// Records a buffer-to-buffer copy (ends the current compute pass).
    pub fn copy(&self, src: &wgpu::Buffer, src_offset: u64, dst: &wgpu::Buffer, dst_offset: u64, bytes: u64) {
        let mut rec = self.inner.recorder.lock().unwrap();
        self.inner.pool.lock().unwrap().mark_pending();
        rec.stats.copies += 1;
        rec.encoder(&self.inner.device).copy_buffer_to_buffer(src, src_offset, dst, dst_offset, bytes);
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

    /// Starts reading `bytes` bytes at `offset` of `buffer` without blocking: records a copy
    /// into a pooled staging buffer, submits, and requests the mapping. The result arrives
    /// when the device is polled (by the host's `device.poll`, or [`PendingRead::wait`]).
    pub fn read_bytes_async(&self, buffer: &wgpu::Buffer, offset: u64, bytes: u64) -> Result<PendingRead> {
        let padded = (bytes.div_ceil(wgpu::COPY_BUFFER_ALIGNMENT) * wgpu::COPY_BUFFER_ALIGNMENT).max(4);
        let staging = self.alloc(BufferKind::Readback, padded)?;
        self.copy(buffer, offset, &staging.buffer, 0, padded);
        let index = self.submit()?;
        let state: Arc<Mutex<Option<std::result::Result<(), wgpu::BufferAsyncError>>>> = Arc::new(Mutex::new(None));
        let slot = state.clone();
        staging.buffer.map_async(wgpu::MapMode::Read, 0..padded, move |r| {
            *slot.lock().unwrap() = Some(r);
        });
        Ok(PendingRead { gpu: self.clone(), staging: Some(staging), bytes, padded, state, index })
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

    /// Reads `bytes` bytes at `offset` of `buffer`: records a copy into a pooled staging
    /// buffer, submits, and waits only for that submission.
    pub fn read_bytes(&self, buffer: &wgpu::Buffer, offset: u64, bytes: u64) -> Result<Vec<u8>> {
        let padded = bytes.div_ceil(wgpu::COPY_BUFFER_ALIGNMENT) * wgpu::COPY_BUFFER_ALIGNMENT;
        if padded == 0 {
            return Ok(Vec::new());
        }
        let staging = self.alloc(BufferKind::Readback, padded)?;
        self.copy(buffer, offset, &staging.buffer, 0, padded);
        let index = self.submit()?;
        let (tx, rx) = std::sync::mpsc::channel();
        staging.buffer.map_async(wgpu::MapMode::Read, 0..padded, move |r| {
            let _ = tx.send(r);
        });
        self.wait(index)?;
        rx.recv()
            .map_err(|_| Error::DeviceLost("readback callback never ran".into()))?
            .map_err(|e| Error::DeviceLost(format!("mapping a readback buffer on {}: {e}", self.describe())))?;
        let data = {
            let view = staging
                .buffer
                .get_mapped_range(0..padded)
                .map_err(|e| Error::Wgpu { context: "reading back".into(), message: e.to_string() })?;
            view[..bytes as usize].to_vec()
        };
        staging.buffer.unmap();
        Ok(data)
    }

    /// Uploads bytes into a buffer. Safe only for a buffer that no pending command uses
    /// (the write lands before every command of the next submit); pooled uploads guarantee it.
    pub(crate) fn write_bytes(&self, buffer: &wgpu::Buffer, offset: u64, data: &[u8]) {
        self.inner.queue.write_buffer(buffer, offset, data);
    }
}

/// A readback in flight (see [`Gpu::read_bytes_async`]).
pub struct PendingRead {
    gpu: Gpu,
    staging: Option<PooledBuffer>,
    bytes: u64,
    padded: u64,
    state: Arc<Mutex<Option<std::result::Result<(), wgpu::BufferAsyncError>>>>,
    index: Option<wgpu::SubmissionIndex>,
}

impl PendingRead {
    /// Whether the data has arrived (after some device poll).
    pub fn is_ready(&self) -> bool {
        self.state.lock().unwrap().is_some()
    }

    /// The bytes, if they have arrived; `None` while the GPU is still working.
    pub fn try_take(&mut self) -> Option<Result<Vec<u8>>> {
        let outcome = self.state.lock().unwrap().take()?;
        let staging = self.staging.take()?;
        Some(
            outcome
                .map_err(|e| Error::DeviceLost(format!("mapping a readback buffer on {}: {e}", self.gpu.describe())))
                .and_then(|_| {
                    let data = {
                        let view = staging
                            .buffer
                            .get_mapped_range(0..self.padded)
                            .map_err(|e| Error::Wgpu { context: "reading back".into(), message: e.to_string() })?;
                        view[..self.bytes as usize].to_vec()
                    };
                    staging.buffer.unmap();
                    Ok(data)
                }),
        )
    }

    /// Blocks until this read (only its submission) has finished and returns the bytes.
    pub fn wait(mut self) -> Result<Vec<u8>> {
        loop {
            if let Some(r) = self.try_take() {
                return r;
            }
            self.gpu.wait(self.index.clone())?;
        }
    }
}
