//! Per-kernel profiling: while on, every dispatch is submitted and waited for on its own,
//! its wall time added to its kernel's entry.

use super::Gpu;
use crate::error::Result;

/// Seconds and dispatches per kernel key.
pub(crate) type KernelProfile = std::collections::HashMap<String, (f64, usize)>;

/// How profiled dispatches are grouped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProfileKeys {
    /// One row per kernel (`family::entry`).
    Kernel,
    /// One row per kernel and workgroup grid (one row per layer shape).
    KernelAndGrid,
}

impl Gpu {
    /// The last recorded dispatch is submitted and waited for, its wall time added to its
    /// kernel's entry (the work queued before it was synchronised by the previous profiled
    /// dispatch, so each entry measures one kernel).
    pub(super) fn time_last_dispatch(&self) -> Result<()> {
        let start = std::time::Instant::now();
        self.synchronize()?;
        let elapsed = start.elapsed().as_secs_f64();
        let by_grid = *self.inner.profile_keys.lock().unwrap() == ProfileKeys::KernelAndGrid;
        let mut guard = self.inner.profile.lock().unwrap();
        if let (Some(p), Some(name)) = (guard.as_mut(), self.inner.recorder.lock().unwrap().last_label.take()) {
            let key = if by_grid {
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

    /// How [`Gpu::profile_kernels`] groups its rows.
    pub fn set_profile_keys(&self, keys: ProfileKeys) {
        *self.inner.profile_keys.lock().unwrap() = keys;
    }
}
