//! The leaf layers: Conv2d, BatchNorm2d, Linear, and Conv2d + BatchNorm2d + activation
//! (torchvision's `Conv2dNormActivation`).

use std::sync::atomic::{AtomicI64, Ordering};

use super::fold_cache::{folded, FoldLayout};
use super::{join, Mode, Module, Slot};
use crate::error::Result;
use crate::gpu::Gpu;
use crate::ops::batchnorm::{self, BatchNormMode, BatchNormParams};
use crate::ops::conv::{self, Conv2dConfig};
use crate::ops::elementwise::{self, Activation};
use crate::ops::matmul::linear;
use crate::rng::Rng;
use crate::tensor::Tensor;

fn param(gpu: &Gpu, values: Vec<f32>, shape: &[usize]) -> Result<Tensor> {
    Ok(Tensor::from_slice(gpu, &values, shape.to_vec())?.requires_grad_leaf())
}

/// torch.nn.Conv2d with square kernels and zero padding.
pub struct Conv2d {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub config: Conv2dConfig,
}

impl Conv2d {
    /// torchvision's MobileNetV3 initialisation: weight ~ N(0, 2 / fan_out) with
    /// fan_out = out_channels · k² (`kaiming_normal_(mode="fan_out")`), bias zero.
    pub fn new(
        gpu: &Gpu,
        rng: &mut Rng,
        cin: usize,
        cout: usize,
        k: usize,
        config: Conv2dConfig,
        bias: bool,
    ) -> Result<Conv2d> {
        let std = (2.0 / (cout * k * k) as f64).sqrt();
        let weight =
            param(gpu, rng.normal_vec(cout * cin / config.groups * k * k, std), &[cout, cin / config.groups, k, k])?;
        let bias = if bias { Some(param(gpu, vec![0.0; cout], &[cout])?) } else { None };
        Ok(Conv2d { weight, bias, config })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        conv::conv2d(x, &self.weight, self.bias.as_ref(), self.config)
    }
}

impl Module for Conv2d {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        f(join(prefix, "weight"), Slot::Param(&mut self.weight));
        if let Some(b) = &mut self.bias {
            f(join(prefix, "bias"), Slot::Param(b));
        }
    }
}

/// torch.nn.BatchNorm2d (affine, tracking running statistics).
pub struct BatchNorm2d {
    pub weight: Tensor,
    pub bias: Tensor,
    pub running_mean: Tensor,
    pub running_var: Tensor,
    pub num_batches_tracked: AtomicI64,
    pub eps: f32,
    /// PyTorch's momentum; `None` is the cumulative average (factor 1 / num_batches_tracked).
    pub momentum: Option<f32>,
}

impl BatchNorm2d {
    /// The layer's state as the batch norm ops take it.
    pub fn params(&self) -> BatchNormParams<'_> {
        BatchNormParams {
            gamma: &self.weight,
            beta: &self.bias,
            running_mean: &self.running_mean,
            running_var: &self.running_var,
            eps: self.eps,
        }
    }

    /// Weight 1, bias 0, running mean 0, running variance 1 (PyTorch and torchvision).
    pub fn new(gpu: &Gpu, channels: usize, eps: f32, momentum: Option<f32>) -> Result<BatchNorm2d> {
        Ok(BatchNorm2d {
            weight: param(gpu, vec![1.0; channels], &[channels])?,
            bias: param(gpu, vec![0.0; channels], &[channels])?,
            running_mean: Tensor::from_slice(gpu, &vec![0.0; channels], [channels])?,
            running_var: Tensor::from_slice(gpu, &vec![1.0; channels], [channels])?,
            num_batches_tracked: AtomicI64::new(0),
            eps,
            momentum,
        })
    }

    pub fn forward(&self, x: &Tensor, mode: Mode) -> Result<Tensor> {
        self.forward_activation(x, mode, None)
    }

    /// The batch norm followed by `activation`, fused into the same kernels.
    pub fn forward_activation(&self, x: &Tensor, mode: Mode, activation: Option<Activation>) -> Result<Tensor> {
        let bn_mode = match mode {
            Mode::Train => self.count_training_batch(),
            Mode::Eval => BatchNormMode::Eval,
        };
        batchnorm::batch_norm_activation(x, self.params(), bn_mode, activation)
    }

    /// [`BatchNorm2d::forward_activation`] in training mode, the batch statistics merged
    /// from `partials`, written by the convolution that produced x.
    pub fn forward_train_from_partials(
        &self,
        x: &Tensor,
        partials: &batchnorm::ChannelPartials,
        activation: Option<Activation>,
    ) -> Result<Tensor> {
        let bn_mode = self.count_training_batch();
        batchnorm::batch_norm_activation_from_partials(x, partials, self.params(), bn_mode, activation)
    }

    /// A training batch: counted, and the running statistics' update factor for it.
    fn count_training_batch(&self) -> BatchNormMode {
        let tracked = self.num_batches_tracked.fetch_add(1, Ordering::Relaxed) + 1;
        let factor = self.momentum.unwrap_or(1.0 / tracked as f32);
        BatchNormMode::Train { factor, update_running: true }
    }
}

impl Module for BatchNorm2d {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        f(join(prefix, "weight"), Slot::Param(&mut self.weight));
        f(join(prefix, "bias"), Slot::Param(&mut self.bias));
        f(join(prefix, "running_mean"), Slot::Buffer(&mut self.running_mean));
        f(join(prefix, "running_var"), Slot::Buffer(&mut self.running_var));
        f(join(prefix, "num_batches_tracked"), Slot::Counter(&self.num_batches_tracked));
    }
}

/// torch.nn.Linear: y = x·Wᵀ + b, W [out, in].
pub struct Linear {
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Linear {
    /// PyTorch's default `nn.Linear` initialisation: weight and bias ~ U(−1/√in, 1/√in)
    /// (`kaiming_uniform_(a=√5)` reduces to that bound).
    pub fn new(gpu: &Gpu, rng: &mut Rng, fin: usize, fout: usize) -> Result<Linear> {
        let bound = 1.0 / (fin as f64).sqrt();
        Ok(Linear {
            weight: param(gpu, rng.uniform_vec(fout * fin, -bound, bound), &[fout, fin])?,
            bias: param(gpu, rng.uniform_vec(fout, -bound, bound), &[fout])?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        linear::linear(x, &self.weight, Some(&self.bias))
    }
}

impl Module for Linear {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        f(join(prefix, "weight"), Slot::Param(&mut self.weight));
        f(join(prefix, "bias"), Slot::Param(&mut self.bias));
    }
}

/// torchvision's `Conv2dNormActivation`: Conv2d (no bias) → BatchNorm2d → activation,
/// named `0` (conv) and `1` (norm).
pub struct ConvBnAct {
    pub conv: Conv2d,
    pub bn: BatchNorm2d,
    pub activation: Option<Activation>,
}

/// MobileNetV3's BatchNorm settings.
pub const BN_EPS: f32 = 0.001;
pub const BN_MOMENTUM: f32 = 0.01;

impl ConvBnAct {
    /// A k×k convolution from `cin` to `cout` channels ('same' padding), its batch norm and
    /// activation.
    pub fn new(
        gpu: &Gpu,
        rng: &mut Rng,
        (cin, cout): (usize, usize),
        k: usize,
        stride: usize,
        groups: usize,
        activation: Option<Activation>,
    ) -> Result<ConvBnAct> {
        let config = Conv2dConfig { stride, padding: (k - 1) / 2, groups };
        Ok(ConvBnAct {
            conv: Conv2d::new(gpu, rng, cin, cout, k, config, false)?,
            bn: BatchNorm2d::new(gpu, cout, BN_EPS, Some(BN_MOMENTUM))?,
            activation,
        })
    }

    pub fn forward(&self, x: &Tensor, mode: Mode) -> Result<Tensor> {
        let y = if mode == Mode::Eval && !crate::autograd::grad_enabled() && self.conv.bias.is_none() {
            // Inference: the batch norm folded into the convolution's weights, one pass over
            // the activations fewer.
            if self.is_pointwise() && crate::ops::elementwise::FusedActivation::of(self.activation).is_ok() {
                // A pointwise convolution's folded weight written K-major: no transpose.
                let (wt, b) = self.fold_kmajor()?;
                return conv::pointwise_kmajor_activation(x, &wt, Some(&b), self.activation);
            }
            let (w, b) = self.fold_plain()?;
            if crate::ops::elementwise::FusedActivation::of(self.activation).is_ok() {
                // ... and the activation applied where the convolution stores its outputs.
                return conv::conv2d_activation(x, &w, Some(&b), self.conv.config, self.activation);
            }
            conv::conv2d(x, &w, Some(&b), self.conv.config)?
        } else {
            if mode == Mode::Train && self.conv.bias.is_none() {
                // A pointwise convolution's GEMM writes the batch statistics beside y.
                if let Some((y, partials)) = conv::conv2d_with_stats(x, &self.conv.weight, self.conv.config)? {
                    return self.bn.forward_train_from_partials(&y, &partials, self.activation);
                }
            }
            // Batch norm and the activation in the same passes (z is recomputed in backward).
            return self.bn.forward_activation(&self.conv.forward(x)?, mode, self.activation);
        };
        match self.activation {
            Some(a) => elementwise::activation(&y, a),
            None => Ok(y),
        }
    }

    /// Inference with no activation: `into += bn(conv(x))`, the batch norm folded into the
    /// pointwise convolution and the sum in the GEMM's epilogue
    /// (`conv::pointwise_kmajor_add_into`). Returns false, `into` untouched, in training mode,
    /// under autograd, with an activation, for a convolution that is not pointwise or where
    /// the GEMM cannot accumulate in place.
    pub fn forward_add_into(&self, x: &Tensor, mode: Mode, into: &Tensor) -> Result<bool> {
        let inference = mode == Mode::Eval && !crate::autograd::grad_enabled();
        if !inference || self.activation.is_some() || self.conv.bias.is_some() || !self.is_pointwise() {
            return Ok(false);
        }
        let (wt, b) = self.fold_kmajor()?;
        conv::pointwise_kmajor_add_into(x, &wt, Some(&b), into)
    }

    /// A 1×1 convolution, stride 1, no padding and no groups: the GEMM path.
    fn is_pointwise(&self) -> bool {
        let c = self.conv.config;
        self.conv.weight.dims()[2..] == [1, 1] && c.stride == 1 && c.padding == 0 && c.groups == 1
    }

    /// The batch norm folded into the pointwise weight, written K-major [Cin, Cout] (kept
    /// across calls inside `nn::keep_folds`).
    pub(super) fn fold_kmajor(&self) -> Result<(Tensor, Tensor)> {
        let bn = &self.bn;
        let (w, g, b) = (&self.conv.weight, &bn.weight, &bn.bias);
        folded(w, FoldLayout::KMajor, || {
            crate::ops::batchnorm::fold::fold_into_pointwise_kmajor(w, g, b, &bn.running_mean, &bn.running_var, bn.eps)
        })
    }

    /// The batch norm folded into the convolution's weight in its own layout (kept as
    /// [`ConvBnAct::fold_kmajor`]'s).
    pub(super) fn fold_plain(&self) -> Result<(Tensor, Tensor)> {
        let bn = &self.bn;
        let (w, g, b) = (&self.conv.weight, &bn.weight, &bn.bias);
        folded(w, FoldLayout::Plain, || {
            crate::ops::batchnorm::fold::fold_into_conv(w, g, b, &bn.running_mean, &bn.running_var, bn.eps)
        })
    }
}

impl Module for ConvBnAct {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        self.conv.visit(&join(prefix, "0"), f);
        self.bn.visit(&join(prefix, "1"), f);
    }
}
