//! Reading buffers back: one mapping path. A copy into a pooled staging buffer is recorded
//! and submitted, the mapping requested; [`PendingRead`] hands the bytes over once the
//! device has been polled, and [`Gpu::read_bytes`] is that read waited for.

use std::sync::{Arc, Mutex};

use super::pool::{BufferKind, PooledBuffer};
use super::Gpu;
use crate::error::{Error, Result};

type MapOutcome = Arc<Mutex<Option<std::result::Result<(), wgpu::BufferAsyncError>>>>;

impl Gpu {
    /// Starts reading `bytes` bytes at `offset` of `buffer` without blocking: records a copy
    /// into a pooled staging buffer, submits, and requests the mapping. The result arrives
    /// when the device is polled (by the host's `device.poll`, or [`PendingRead::wait`]).
    pub fn read_bytes_async(&self, buffer: &wgpu::Buffer, offset: u64, bytes: u64) -> Result<PendingRead> {
        let padded = (bytes.div_ceil(wgpu::COPY_BUFFER_ALIGNMENT) * wgpu::COPY_BUFFER_ALIGNMENT).max(4);
        let staging = self.alloc(BufferKind::Readback, padded)?;
        self.copy(buffer, offset, &staging.buffer, 0, padded);
        let index = self.submit()?;
        let state: MapOutcome = Arc::new(Mutex::new(None));
        let slot = state.clone();
        staging.buffer.map_async(wgpu::MapMode::Read, 0..padded, move |r| {
            *slot.lock().unwrap() = Some(r);
        });
        Ok(PendingRead { gpu: self.clone(), staging: Some(staging), bytes, padded, state, index })
    }

    /// Reads `bytes` bytes at `offset` of `buffer`, waiting only for that submission.
    pub fn read_bytes(&self, buffer: &wgpu::Buffer, offset: u64, bytes: u64) -> Result<Vec<u8>> {
        if bytes == 0 {
            return Ok(Vec::new());
        }
        self.read_bytes_async(buffer, offset, bytes)?.wait()
    }
}

/// A readback in flight (see [`Gpu::read_bytes_async`]).
pub struct PendingRead {
    gpu: Gpu,
    staging: Option<PooledBuffer>,
    bytes: u64,
    padded: u64,
    state: MapOutcome,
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
    /// (Dropping a read that was never taken waits for it too: its staging buffer goes back
    /// to the pool only unmapped.)
    pub fn wait(mut self) -> Result<Vec<u8>> {
        loop {
            if let Some(r) = self.try_take() {
                return r;
            }
            self.gpu.wait(self.index.clone())?;
        }
    }
}

impl Drop for PendingRead {
    fn drop(&mut self) {
        let Some(staging) = self.staging.take() else { return };
        // The mapping may still be in flight: finish it, then unmap before the buffer is reused.
        if self.state.lock().unwrap().is_none() && self.gpu.wait(self.index.clone()).is_err() {
            // A lost device: the buffer is unusable anyway; keep it out of the pool.
            std::mem::forget(staging);
            return;
        }
        if matches!(*self.state.lock().unwrap(), Some(Ok(()))) {
            staging.buffer.unmap();
        }
    }
}
