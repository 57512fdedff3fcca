//! Folded weights kept across the batches of one inference pass. In evaluation mode a
//! `ConvBnAct` folds its batch norm into the convolution's weights on every call (one
//! `batchnorm::fold` dispatch a layer, 46 a forward): a pass over thousands of images in
//! batches of 32 folded the same weights a hundred times. Inside [`keep_folds`] each layer
//! folds once and reuses the result until the guard drops.

use std::cell::RefCell;
use std::collections::HashMap;
use std::marker::PhantomData;

use crate::error::Result;
use crate::tensor::Tensor;

/// Which fold of a weight: plain (the convolution's own layout), K-major (a pointwise one's),
/// or a depthwise one's with each channel repeated for this many images (channel-major
/// inference, `channel_major.rs`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum FoldLayout {
    Plain,
    KMajor,
    RepeatedPerImage(usize),
}

#[derive(Default)]
struct Kept {
    /// Open guards on this thread (scopes nest; the outermost one clears).
    depth: usize,
    /// Keyed by the weight's context and id (ids are per context) and the fold's layout.
    folds: HashMap<(usize, u64, FoldLayout), (Tensor, Tensor)>,
    /// Folds made on this thread, kept or not (tests count them).
    made: u64,
}

thread_local! {
    static KEPT: RefCell<Kept> = RefCell::new(Kept::default());
}

/// While alive, evaluation-mode layers on this thread fold each weight once and reuse the
/// fold. The caller promises that no parameter or running statistic of the model changes while
/// the guard lives (an inference pass over many batches: no optimizer step, no training-mode
/// forward, no weights loaded); the folds are dropped with the outermost guard.
#[must_use = "the folds are kept only while the guard lives"]
pub struct KeepFolds {
    /// Tied to the thread whose cache it opened.
    _not_send: PhantomData<*const ()>,
}

/// Opens a [`KeepFolds`] scope on this thread.
pub fn keep_folds() -> KeepFolds {
    KEPT.with(|k| k.borrow_mut().depth += 1);
    KeepFolds { _not_send: PhantomData }
}

impl Drop for KeepFolds {
    fn drop(&mut self) {
        KEPT.with(|k| {
            let mut k = k.borrow_mut();
            k.depth -= 1;
            if k.depth == 0 {
                k.folds.clear();
            }
        });
    }
}

/// The fold of `weight` in `layout`: kept from an earlier call inside a [`keep_folds`] scope,
/// else made by `fold` (and kept when a scope is open).
pub(crate) fn folded(
    weight: &Tensor,
    layout: FoldLayout,
    fold: impl FnOnce() -> Result<(Tensor, Tensor)>,
) -> Result<(Tensor, Tensor)> {
    let key = (weight.gpu().context_id(), weight.id(), layout);
    let (open, kept) = KEPT.with(|k| {
        let k = k.borrow();
        (k.depth > 0, k.folds.get(&key).cloned())
    });
    if let Some(pair) = kept {
        return Ok(pair);
    }
    let pair = fold()?;
    KEPT.with(|k| {
        let mut k = k.borrow_mut();
        k.made += 1;
        if open {
            k.folds.insert(key, pair.clone());
        }
    });
    Ok(pair)
}

/// How many folds this thread keeps now, and how many it has made (tests).
#[doc(hidden)]
pub fn fold_counts() -> (usize, u64) {
    KEPT.with(|k| {
        let k = k.borrow();
        (k.folds.len(), k.made)
    })
}
