//! Lazy command recording: ops append dispatches to one pending encoder and compute pass;
//! kernel parameters are packed into pooled uniform chunks uploaded once per submit.

use std::sync::{Arc, Mutex};

use super::pool::{BufferKind, BufferPool, PooledBuffer};
use super::texels::TexelMirrors;

/// Size of one uniform chunk holding the parameters of many dispatches.
const PARAMS_CHUNK_BYTES: u64 = 64 * 1024;

/// Counters of recorded work, for tests and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RecorderStats {
    pub submits: u64,
    pub compute_passes: u64,
    pub dispatches: u64,
    pub copies: u64,
    pub bind_groups_created: u64,
}

struct ParamsChunk {
    buffer: PooledBuffer,
    bytes: Vec<u8>,
}

/// Parameter slots for the pending batch. Chunks are reused after the submit that uploads them.
pub(crate) struct ParamsArena {
    align: u64,
    chunks: Vec<ParamsChunk>,
    /// Index of the chunk being filled; chunks before it are full.
    current: usize,
}

impl ParamsArena {
    pub(crate) fn new(align: u64) -> Self {
        ParamsArena { align: align.max(16), chunks: Vec::new(), current: 0 }
    }

    /// Reserves a slot for `data`; returns its buffer and offset.
    pub(crate) fn push(&mut self, pool: &Arc<Mutex<BufferPool>>, data: &[u8]) -> (wgpu::Buffer, u64) {
        let need = (data.len() as u64).div_ceil(self.align) * self.align;
        assert!(need <= PARAMS_CHUNK_BYTES, "kernel params of {} bytes exceed a chunk", data.len());
        loop {
            if self.current == self.chunks.len() {
                let buffer = PooledBuffer::new(pool, BufferKind::Uniform, PARAMS_CHUNK_BYTES);
                self.chunks.push(ParamsChunk { buffer, bytes: Vec::with_capacity(PARAMS_CHUNK_BYTES as usize) });
            }
            let chunk = &mut self.chunks[self.current];
            let offset = chunk.bytes.len() as u64;
            if offset + need <= PARAMS_CHUNK_BYTES {
                chunk.bytes.extend_from_slice(data);
                chunk.bytes.resize((offset + need) as usize, 0);
                return (chunk.buffer.buffer.clone(), offset);
            }
            self.current += 1;
        }
    }

    /// Uploads all used slots (they land before the commands of the next submit) and resets.
    pub(crate) fn flush(&mut self, queue: &wgpu::Queue) {
        for chunk in &mut self.chunks {
            if !chunk.bytes.is_empty() {
                queue.write_buffer(&chunk.buffer.buffer, 0, &chunk.bytes);
                chunk.bytes.clear();
            }
        }
        self.current = 0;
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.chunks.first().is_none_or(|c| c.bytes.is_empty())
    }
}

/// The pending encoder and compute pass.
pub(crate) struct Recorder {
    pub(crate) encoder: Option<wgpu::CommandEncoder>,
    pub(crate) pass: Option<wgpu::ComputePass<'static>>,
    pub(crate) params: ParamsArena,
    /// Textures that `Access::Texels` bindings are copied into.
    pub(crate) mirrors: TexelMirrors,
    pub(crate) stats: RecorderStats,
    /// (family, entry) of the last recorded dispatch, for the kernel profiler.
    pub(crate) last_label: Option<(&'static str, &'static str, (u32, u32, u32))>,
}

impl Recorder {
    pub(crate) fn new(uniform_align: u64) -> Self {
        Recorder {
            encoder: None,
            pass: None,
            params: ParamsArena::new(uniform_align),
            mirrors: TexelMirrors::default(),
            stats: RecorderStats::default(),
            last_label: None,
        }
    }

    pub(crate) fn encoder(&mut self, device: &wgpu::Device) -> &mut wgpu::CommandEncoder {
        self.pass = None;
        self.encoder.get_or_insert_with(|| {
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("relmobnet") })
        })
    }

    pub(crate) fn pass(&mut self, device: &wgpu::Device) -> &mut wgpu::ComputePass<'static> {
        if self.pass.is_none() {
            let encoder = self.encoder(device);
            let pass = encoder
                .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("relmobnet"), timestamp_writes: None })
                .forget_lifetime();
            self.pass = Some(pass);
            self.stats.compute_passes += 1;
        }
        self.pass.as_mut().unwrap()
    }

    /// Records the copy of `b` into the texel mirror of binding `slot` (ends the pass).
    pub(crate) fn mirror(
        &mut self,
        device: &wgpu::Device,
        slot: usize,
        b: &super::Binding<'_>,
    ) -> crate::error::Result<wgpu::TextureView> {
        self.encoder(device);
        let encoder = self.encoder.as_mut().expect("encoder() created it");
        let (view, copied) = self.mirrors.mirror(device, encoder, slot, b)?;
        self.stats.copies += copied as u64;
        Ok(view)
    }

    /// Ends the pass and hands out the encoder's commands, uploading the params first.
    pub(crate) fn finish(&mut self, queue: &wgpu::Queue) -> Option<wgpu::CommandBuffer> {
        self.pass = None;
        self.mirrors.invalidate_all();
        let encoder = self.encoder.take();
        if encoder.is_some() || !self.params.is_empty() {
            self.params.flush(queue);
        }
        encoder.map(|e| e.finish())
    }

    pub(crate) fn has_pending(&self) -> bool {
        self.encoder.is_some()
    }
}
