//! Buffer pool: reuses freed buffers by size class, and counts every real allocation.
//!
//! A buffer returns to the pool when the last tensor that uses it drops. Kernel outputs
//! (`Storage`) may reuse a freed buffer at once: commands in one encoder run in order and
//! wgpu inserts the barriers. Uploads (`Upload`) are different: `queue.write_buffer` lands
//! before every command of the next submit, so an upload buffer freed while unsubmitted
//! commands may still read it waits for that submit. Keeping the two kinds apart makes the
//! set of buffers a repeated step needs identical from the second step on, so a steady
//! training loop allocates nothing.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// What a pooled buffer is used for; each kind has its own usage flags and free lists.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BufferKind {
    /// Tensor storage written by kernels: STORAGE | COPY_SRC | COPY_DST.
    Storage,
    /// Tensor storage written by the host (`queue.write_buffer`): same usage.
    Upload,
    /// Kernel parameters: UNIFORM | COPY_DST.
    Uniform,
    /// Readback staging: MAP_READ | COPY_DST.
    Readback,
}

impl BufferKind {
    fn usage(self) -> wgpu::BufferUsages {
        use wgpu::BufferUsages as U;
        match self {
            BufferKind::Storage | BufferKind::Upload => U::STORAGE | U::COPY_SRC | U::COPY_DST,
            BufferKind::Uniform => U::UNIFORM | U::COPY_DST,
            BufferKind::Readback => U::MAP_READ | U::COPY_DST,
        }
    }

    fn label(self) -> &'static str {
        match self {
            BufferKind::Storage => "relmobnet storage",
            BufferKind::Upload => "relmobnet upload",
            BufferKind::Uniform => "relmobnet params",
            BufferKind::Readback => "relmobnet readback",
        }
    }
}

/// Counters of the pool, for tests and benchmarks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Storage buffers (kernel outputs and uploads) created since the device was opened.
    pub storage_allocations: u64,
    /// Uniform (parameter) buffers created.
    pub uniform_allocations: u64,
    /// Readback staging buffers created.
    pub readback_allocations: u64,
    /// Bytes of all buffers the pool has created and still owns (live or free).
    pub pool_bytes: u64,
    /// Largest value `pool_bytes` has reached.
    pub high_water_bytes: u64,
    /// Bytes held by live (handed-out) buffers now.
    pub live_bytes: u64,
}

impl PoolStats {
    /// All buffers created, of every kind.
    pub fn total_allocations(&self) -> u64 {
        self.storage_allocations + self.uniform_allocations + self.readback_allocations
    }
}

/// Rounds a request up to its size class: multiples of 256 B up to 4 KiB, then eight
/// classes per power of two (at most 12.5 % slack), so repeated shapes hit the same class.
pub fn size_class(bytes: u64) -> u64 {
    let bytes = bytes.max(16);
    if bytes <= 4096 {
        return bytes.div_ceil(256) * 256;
    }
    let top = 63 - bytes.leading_zeros();
    let step = 1u64 << (top - 3);
    bytes.div_ceil(step) * step
}

type Key = (BufferKind, u64);

pub(crate) struct BufferPool {
    device: wgpu::Device,
    /// Ready for reuse.
    free: HashMap<Key, Vec<wgpu::Buffer>>,
    /// Upload buffers freed while commands were pending: reusable after the next submit.
    recently_freed: HashMap<Key, Vec<wgpu::Buffer>>,
    /// Whether commands are recorded and not yet submitted (they may read freed buffers).
    pending_commands: bool,
    stats: PoolStats,
}

impl BufferPool {
    pub(crate) fn new(device: wgpu::Device) -> Self {
        BufferPool {
            device,
            free: HashMap::new(),
            recently_freed: HashMap::new(),
            pending_commands: false,
            stats: PoolStats::default(),
        }
    }

    pub(crate) fn stats(&self) -> PoolStats {
        self.stats
    }

    /// Hands out a buffer of at least `bytes`; returns it with its size class.
    pub(crate) fn acquire(&mut self, kind: BufferKind, bytes: u64) -> (wgpu::Buffer, u64) {
        let class = size_class(bytes);
        let key = (kind, class);
        let buffer = match self.free.get_mut(&key).and_then(Vec::pop) {
            Some(b) => b,
            None => {
                match kind {
                    BufferKind::Storage | BufferKind::Upload => self.stats.storage_allocations += 1,
                    BufferKind::Uniform => self.stats.uniform_allocations += 1,
                    BufferKind::Readback => self.stats.readback_allocations += 1,
                }
                self.stats.pool_bytes += class;
                self.stats.high_water_bytes = self.stats.high_water_bytes.max(self.stats.pool_bytes);
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(kind.label()),
                    size: class,
                    usage: kind.usage(),
                    mapped_at_creation: false,
                })
            }
        };
        self.stats.live_bytes += class;
        (buffer, class)
    }

    /// Records that unsubmitted commands exist.
    pub(crate) fn mark_pending(&mut self) {
        self.pending_commands = true;
    }

    /// Takes a buffer back. While unsubmitted commands exist, an upload buffer waits for the
    /// next submit (submitted work is ordered before any later upload).
    pub(crate) fn release(&mut self, kind: BufferKind, class: u64, buffer: wgpu::Buffer) {
        self.stats.live_bytes -= class;
        let deferred = kind == BufferKind::Upload && self.pending_commands;
        let list = if deferred { &mut self.recently_freed } else { &mut self.free };
        list.entry((kind, class)).or_default().push(buffer);
    }

    /// Called after a submit: every freed buffer is now safe for uploads too.
    pub(crate) fn after_submit(&mut self) {
        self.pending_commands = false;
        for (key, mut list) in self.recently_freed.drain() {
            self.free.entry(key).or_default().append(&mut list);
        }
    }

    /// Destroys all free buffers (after a run with other shapes, say).
    pub(crate) fn trim(&mut self) {
        for (_, list) in self.free.drain().chain(self.recently_freed.drain()) {
            for b in list {
                self.stats.pool_bytes -= b.size();
                b.destroy();
            }
        }
    }
}

/// A buffer on loan from the pool; it returns there on drop.
pub(crate) struct PooledBuffer {
    pub(crate) buffer: wgpu::Buffer,
    kind: BufferKind,
    class: u64,
    pool: Arc<Mutex<BufferPool>>,
}

impl PooledBuffer {
    pub(crate) fn new(pool: &Arc<Mutex<BufferPool>>, kind: BufferKind, bytes: u64) -> Self {
        let (buffer, class) = pool.lock().unwrap().acquire(kind, bytes);
        PooledBuffer { buffer, kind, class, pool: pool.clone() }
    }
}

impl Drop for PooledBuffer {
    fn drop(&mut self) {
        if let Ok(mut pool) = self.pool.lock() {
            pool.release(self.kind, self.class, self.buffer.clone());
        }
    }
}

impl std::fmt::Debug for PooledBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PooledBuffer({:?}, {} B)", self.kind, self.class)
    }
}

#[cfg(test)]
mod tests {
    use super::size_class;

    #[test]
    fn size_classes_round_up_with_bounded_slack() {
        assert_eq!(size_class(1), 256);
        assert_eq!(size_class(256), 256);
        assert_eq!(size_class(257), 512);
        assert_eq!(size_class(4096), 4096);
        assert_eq!(size_class(4097), 4608);
        for bytes in [5000u64, 123_457, 9_999_999, 1 << 27] {
            let c = size_class(bytes);
            assert!(c >= bytes && (c - bytes) as f64 <= bytes as f64 * 0.125, "{bytes} -> {c}");
        }
    }
}
