//! Layers built from ops, with named parameters and buffers in PyTorch's `state_dict`
//! naming, so torchvision weights load as they are and PyTorch can load what we save.

mod channel_major;
mod fold_cache;
mod layers;
mod mobilenet;
mod relmobnet;
mod transformer_net;

#[doc(hidden)]
pub use fold_cache::fold_counts;
pub use fold_cache::{keep_folds, KeepFolds};
pub use layers::{BatchNorm2d, Conv2d, ConvBnAct, Linear};
pub use mobilenet::{
    backbone_shapes, make_divisible, BackboneShapes, BlockConfig, BlockShape, InvertedResidual, LateStages,
    MobileNetV3Large, FIXABLE, MOBILENET_V3_LARGE,
};
pub use relmobnet::{PendingPose, PoseHead, RelMobNet, RelativePose, FEATURES};
pub use transformer_net::{detect_layout, ChannelOrder, TransformerNet, Upsampling};

use std::sync::atomic::AtomicI64;

use crate::tensor::Tensor;

/// Training (batch statistics, running statistics updated) or evaluation behaviour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}

/// One entry of a module's state, by name.
pub enum Slot<'a> {
    /// A trainable tensor (requires gradients).
    Param(&'a mut Tensor),
    /// A non-trainable tensor (running statistics).
    Buffer(&'a mut Tensor),
    /// An integer counter stored as an int64 scalar (`num_batches_tracked`).
    Counter(&'a AtomicI64),
}

/// A layer or a model: enumerates its state in `state_dict` order with dotted names.
pub trait Module {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>));

    /// (name, tensor) of every trainable parameter, cloned handles.
    fn parameters(&mut self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        self.visit("", &mut |name, slot| {
            if let Slot::Param(t) = slot {
                out.push((name, t.clone()));
            }
        });
        out
    }
}

/// Joins a prefix and a name with a dot.
pub(crate) fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}
