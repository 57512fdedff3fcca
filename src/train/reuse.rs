//! Passes over a backbone whose results depend on nothing but its bits and their inputs (a
//! feature pass, a batch-norm recalibration), kept by each thread and reused when the same
//! backbone meets the same inputs again: an experiment's two-stage and one-stage runs both
//! start from the pretrained backbone with the same recalibration sample, and each such pass
//! costs seconds to a minute on a CPU.

use crate::data::dataset::PairSet;
use crate::error::Result;
use crate::nn::{Module, RelMobNet, Slot};

/// Whether a pass ran or its kept result was reused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    Computed,
    Reused,
}

/// FNV-1a of what a pass's result depends on.
pub(crate) struct Fingerprint(u64);

impl Fingerprint {
    pub(crate) fn new() -> Fingerprint {
        Fingerprint(0xcbf2_9ce4_8422_2325)
    }

    pub(crate) fn eat(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = (self.0 ^ *b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }

    /// The backbone's parameters (their bits) and, with `buffers`, its batch-norm statistics.
    pub(crate) fn eat_backbone(&mut self, model: &mut RelMobNet, buffers: bool) -> Result<()> {
        let mut tensors = Vec::new();
        model.features.visit("features", &mut |_, slot| match slot {
            Slot::Param(t) => tensors.push(t.clone()),
            Slot::Buffer(t) if buffers => tensors.push(t.clone()),
            Slot::Buffer(_) | Slot::Counter(_) => {}
        });
        for t in tensors {
            self.eat(bytemuck::cast_slice(&t.to_vec()?));
        }
        Ok(())
    }

    /// The pairs `indices` of `set`, in that order, by scene and frame names.
    pub(crate) fn eat_pairs(&mut self, set: &PairSet, indices: impl IntoIterator<Item = usize>) {
        for i in indices {
            let s = &set.samples[i];
            self.eat(format!("{}/{}/{};", set.scene_names[s.scene], s.name1, s.name2).as_bytes());
        }
    }

    pub(crate) fn finish(&self) -> u64 {
        self.0
    }
}

/// A thread's last `capacity` results, newest last, each with the fingerprint it came from.
pub(crate) struct Kept<T> {
    capacity: usize,
    entries: Vec<(u64, T)>,
}

impl<T: Clone> Kept<T> {
    pub(crate) const fn new(capacity: usize) -> Kept<T> {
        Kept { capacity, entries: Vec::new() }
    }

    pub(crate) fn find(&self, key: u64) -> Option<T> {
        self.entries.iter().find(|(k, _)| *k == key).map(|(_, v)| v.clone())
    }

    pub(crate) fn keep(&mut self, key: u64, value: T) {
        if self.entries.len() == self.capacity {
            self.entries.remove(0);
        }
        self.entries.push((key, value));
    }
}
