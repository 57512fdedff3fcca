//! Texel mirrors: a storage-buffer range copied into a read-only `rgba32float` storage
//! texture, so a kernel reads it with `textureLoad` instead of storage-buffer loads.
//!
//! Why: on lavapipe a storage-buffer vec4 load becomes, for every SIMD lane and every
//! component, a bounds-checked scalar load behind a branch (≈ 5.7 core-ns per lane and
//! vec4), where a storage-texture texel load is one vectorised fetch (≈ 2.4 ns) and the copy
//! into the texture is a memcpy (≈ 7 GB/s). Kernels bound by their loads (the GEMMs) run
//! ≈ 1.8× faster with the copy included (docs/PERFORMANCE.md). On a GPU storage-buffer loads
//! are cheap already, so mirrors are on by default only for CPU adapters.
//!
//! Layout: texel i (elements 4i .. 4i + 3 of the range) sits at (i % ROW, i / ROW).
//! A kernel binding marked [`Access::Texels`](super::Access::Texels) is given a buffer
//! range by its caller; the dispatch copies it into that binding's texture first.

use super::Binding;
use crate::error::{Error, Result};

/// The mirrors' texel format (`vec4<f32>` per texel).
pub const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Float;
/// Texels per texture row; shaders index texel i at (i % ROW, i / ROW).
pub const ROW: u32 = 4096;
const ROW_BYTES: u64 = ROW as u64 * 16;
/// `RELMOBNET_TEXELS=0` or `=1` turns the mirrors off or on whatever the adapter, for the
/// command line (`GpuOptions::from_env`).
pub const TEXELS_ENV: &str = "RELMOBNET_TEXELS";

/// Texture rows a range of `bytes` needs.
pub(crate) fn rows_for(bytes: u64) -> u64 {
    bytes.div_ceil(ROW_BYTES).max(1)
}

/// The range a mirror of `b` copies: `b` with its size rounded up to whole texels, where
/// the buffer has room (a pooled buffer usually has; the extra values are never used).
pub(crate) fn padded<'a>(b: &Binding<'a>) -> Option<Binding<'a>> {
    let size = b.size.div_ceil(16) * 16;
    (b.offset.is_multiple_of(16) && b.offset + size <= b.buffer.size()).then_some(Binding { size, ..*b })
}

/// Whether the adapter can read `FORMAT` through read-only storage textures.
pub(crate) fn adapter_supports(adapter: &wgpu::Adapter) -> bool {
    let f = adapter.get_texture_format_features(FORMAT);
    f.allowed_usages.contains(wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_DST)
        && f.flags.contains(wgpu::TextureFormatFeatureFlags::STORAGE_READ_ONLY)
}

/// The default where the options do not choose: on for CPU adapters.
pub(crate) fn default_on(device_type: Option<wgpu::DeviceType>) -> bool {
    device_type == Some(wgpu::DeviceType::Cpu)
}

struct Mirror {
    rows: u32,
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    /// The range the texture holds a copy of, while that range is unchanged.
    holds: Option<(wgpu::Buffer, u64, u64)>,
}

/// One texture per binding slot, kept and grown to the largest range mirrored there.
/// Commands in one encoder run in order (wgpu inserts the barriers), so the next
/// dispatch's copy into a slot's texture lands after the previous dispatch has read it.
/// A slot that already holds the range is not copied again (batch norm's two passes read
/// the same tensors at the same bindings): the dispatch invalidates the slots of every
/// buffer it writes, a buffer copy those of its destination, a submit all of them (the host
/// may write buffers between submits).
#[derive(Default)]
pub(crate) struct TexelMirrors {
    slots: Vec<Option<Mirror>>,
}

impl TexelMirrors {
    /// Records the copy of `b` into the texture of `slot` (unless it holds `b` already) and
    /// returns the texture's view and whether a copy was recorded.
    pub(crate) fn mirror(
        &mut self,
        device: &wgpu::Device,
        encoder: &mut wgpu::CommandEncoder,
        slot: usize,
        b: &Binding<'_>,
    ) -> Result<(wgpu::TextureView, bool)> {
        let Some(b) = padded(b) else {
            return Err(Error::InvalidArgument(format!(
                "a texel mirror needs a 16-byte aligned range, got offset {} and {} bytes",
                b.offset, b.size
            )));
        };
        let rows = rows_for(b.size) as u32;
        if self.slots.len() <= slot {
            self.slots.resize_with(slot + 1, || None);
        }
        let mirror = match &mut self.slots[slot] {
            Some(m) if m.rows >= rows => m,
            entry => entry.insert(new_mirror(device, rows.next_power_of_two())),
        };
        let range = (b.buffer.clone(), b.offset, b.size);
        if mirror.holds.as_ref() == Some(&range) {
            return Ok((mirror.view.clone(), false));
        }
        mirror.holds = Some(range);
        let full_rows = (b.size / ROW_BYTES) as u32;
        let copy = |encoder: &mut wgpu::CommandEncoder, offset: u64, origin_y: u32, width: u32, height: u32| {
            encoder.copy_buffer_to_texture(
                wgpu::TexelCopyBufferInfo {
                    buffer: b.buffer,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset,
                        bytes_per_row: Some(ROW_BYTES as u32),
                        rows_per_image: None,
                    },
                },
                wgpu::TexelCopyTextureInfo {
                    texture: &mirror.texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d { x: 0, y: origin_y, z: 0 },
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
            );
        };
        if full_rows > 0 {
            copy(encoder, b.offset, 0, ROW, full_rows);
        }
        let rest = ((b.size % ROW_BYTES) / 16) as u32;
        if rest > 0 {
            copy(encoder, b.offset + full_rows as u64 * ROW_BYTES, full_rows, rest, 1);
        }
        Ok((mirror.view.clone(), true))
    }

    /// Forgets the copies of `buffer` (it is about to be written).
    pub(crate) fn invalidate(&mut self, buffer: &wgpu::Buffer) {
        for m in self.slots.iter_mut().flatten() {
            if m.holds.as_ref().is_some_and(|(b, _, _)| b == buffer) {
                m.holds = None;
            }
        }
    }

    /// Forgets every copy.
    pub(crate) fn invalidate_all(&mut self) {
        for m in self.slots.iter_mut().flatten() {
            m.holds = None;
        }
    }
}

fn new_mirror(device: &wgpu::Device, rows: u32) -> Mirror {
    let texture = device.create_texture(&wgpu::TextureDescriptor {
        label: Some("relmobnet texels"),
        size: wgpu::Extent3d { width: ROW, height: rows, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: FORMAT,
        usage: wgpu::TextureUsages::STORAGE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
    Mirror { rows, texture, view, holds: None }
}
