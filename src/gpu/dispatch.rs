//! Recording a kernel: the bindings checked against the kernel's table and the device's
//! limits, the pipeline taken from the cache, the bind group built, the dispatch recorded.

use super::kernels::{Access, KernelParams, KernelSpec, OverrideValue};
use super::pipelines::pop_scope;
use super::{Binding, Bound, Gpu};
use crate::error::{Error, Result};

impl Gpu {
    /// Records one dispatch of `spec` into the pending compute pass.
    ///
    /// `params` is the family's Params struct; `buffers` are bindings 1.. in the order of
    /// `spec.storage`; `overrides` set the family's override constants.
    pub fn dispatch<P: KernelParams>(
        &self,
        spec: &KernelSpec,
        overrides: &[OverrideValue],
        params: &P,
        buffers: &[Binding<'_>],
        workgroups: (u32, u32, u32),
    ) -> Result<()> {
        let bound: Vec<Bound<'_>> = buffers.iter().map(|b| Bound::Buffer(*b)).collect();
        self.dispatch_bound(spec, overrides, params, &bound, workgroups)
    }

    /// [`Gpu::dispatch`] with texture bindings among the resources (in `spec.storage` order).
    pub fn dispatch_bound<P: KernelParams>(
        &self,
        spec: &KernelSpec,
        overrides: &[OverrideValue],
        params: &P,
        buffers: &[Bound<'_>],
        workgroups: (u32, u32, u32),
    ) -> Result<()> {
        self.check_dispatch(spec, std::mem::size_of::<P>(), buffers, workgroups)?;
        if workgroups.0 == 0 || workgroups.1 == 0 || workgroups.2 == 0 {
            return Ok(());
        }
        self.record_dispatch(spec, overrides, bytemuck::bytes_of(params), buffers, workgroups)?;
        if self.inner.profile.lock().unwrap().is_some() {
            // Time this dispatch alone: finish what was queued before it, then it.
            self.time_last_dispatch()?;
        }
        Ok(())
    }

    /// The dispatch's resources against the kernel's table and the device's limits.
    fn check_dispatch(
        &self,
        spec: &KernelSpec,
        params_size: usize,
        buffers: &[Bound<'_>],
        workgroups: (u32, u32, u32),
    ) -> Result<()> {
        let name = || format!("{}::{}", spec.family.name, spec.entry);
        if params_size != spec.family.params_size {
            return Err(Error::InvalidArgument(format!(
                "{}: Params of {params_size} bytes, the family's are {}",
                name(),
                spec.family.params_size
            )));
        }
        if buffers.len() != spec.storage.len() {
            return Err(Error::InvalidArgument(format!(
                "{} takes {} storage buffers, got {}",
                name(),
                spec.storage.len(),
                buffers.len()
            )));
        }
        for (bound, access) in buffers.iter().zip(spec.storage) {
            if *access == Access::Texels {
                let Bound::Buffer(b) = bound else {
                    return Err(Error::InvalidArgument(format!("{}: a texel binding takes a buffer", name())));
                };
                if !self.texels_fit(b) {
                    return Err(Error::Limit(format!(
                        "{}: a texel mirror of {} bytes does not fit {} (needs 16-byte multiples and \
                         rgba32float storage textures of {} rows)",
                        name(),
                        b.size,
                        self.describe(),
                        super::texels::rows_for(b.size)
                    )));
                }
                continue;
            }
            if matches!(bound, Bound::Texture(_)) != (*access == Access::Texture) {
                return Err(Error::InvalidArgument(format!(
                    "{}: binding kinds do not match the kernel's table",
                    name()
                )));
            }
        }
        let limits = &self.inner.limits;
        for b in buffers.iter().filter_map(|b| if let Bound::Buffer(b) = b { Some(b) } else { None }) {
            if b.size > limits.max_storage_buffer_binding_size {
                return Err(Error::Limit(format!(
                    "{}: a binding of {} bytes exceeds max_storage_buffer_binding_size = {} of {}; \
                     reduce the batch size or the input height",
                    name(),
                    b.size,
                    limits.max_storage_buffer_binding_size,
                    self.describe()
                )));
            }
        }
        let maxw = limits.max_compute_workgroups_per_dimension;
        if workgroups.0 > maxw || workgroups.1 > maxw || workgroups.2 > maxw {
            return Err(Error::Limit(format!(
                "{}: dispatch {:?} exceeds max_compute_workgroups_per_dimension = {maxw} of {}",
                name(),
                workgroups,
                self.describe()
            )));
        }
        Ok(())
    }

    /// Binds and records a checked dispatch.
    fn record_dispatch(
        &self,
        spec: &KernelSpec,
        overrides: &[OverrideValue],
        params: &[u8],
        buffers: &[Bound<'_>],
        workgroups: (u32, u32, u32),
    ) -> Result<()> {
        let device = &self.inner.device;
        let cached = self.inner.pipelines.lock().unwrap().get(device, spec, overrides)?;
        let mut rec = self.inner.recorder.lock().unwrap();
        // Before recording, under the recorder lock: from now until the next submit, freed
        // upload buffers may still be read by pending commands (lock order: recorder, pool).
        self.inner.pool.lock().unwrap().mark_pending();
        let (params_buffer, params_offset) = rec.params.push(&self.inner.pool, params);
        // Texel bindings: their ranges copied into the slots' textures before the dispatch.
        let mut views = Vec::new();
        for (slot, (b, access)) in buffers.iter().zip(spec.storage).enumerate() {
            if let (Access::Texels, Bound::Buffer(b)) = (access, b) {
                views.push((slot, rec.mirror(device, slot, b)?));
            }
        }
        let mut entries = Vec::with_capacity(buffers.len() + 1);
        entries.push(wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &params_buffer,
                offset: params_offset,
                size: wgpu::BufferSize::new(params.len() as u64),
            }),
        });
        for (i, b) in buffers.iter().enumerate() {
            let resource = match b {
                _ if spec.storage[i] == Access::Texels => {
                    let view = &views.iter().find(|(slot, _)| *slot == i).unwrap().1;
                    wgpu::BindingResource::TextureView(view)
                }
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
        pop_scope(scope, || format!("binding {}::{}", spec.family.name, spec.entry))?;
        rec.stats.bind_groups_created += 1;
        rec.stats.dispatches += 1;
        rec.last_label = Some((spec.family.name, spec.entry, workgroups));
        // Mirrors of the buffers this dispatch writes are stale after it.
        for (b, access) in buffers.iter().zip(spec.storage) {
            if let (Access::ReadWrite, Bound::Buffer(b)) = (access, b) {
                rec.mirrors.invalidate(b.buffer);
            }
        }
        let pass = rec.pass(device);
        pass.set_pipeline(&cached.pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(workgroups.0, workgroups.1, workgroups.2);
        Ok(())
    }

    /// Records a buffer-to-buffer copy (ends the current compute pass).
    pub fn copy(&self, src: &wgpu::Buffer, src_offset: u64, dst: &wgpu::Buffer, dst_offset: u64, bytes: u64) {
        let mut rec = self.inner.recorder.lock().unwrap();
        self.inner.pool.lock().unwrap().mark_pending();
        rec.stats.copies += 1;
        rec.mirrors.invalidate(dst);
        rec.encoder(&self.inner.device).copy_buffer_to_buffer(src, src_offset, dst, dst_offset, bytes);
    }
}
