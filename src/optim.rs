//! Adam with PyTorch's semantics (`torch.optim.Adam`, amsgrad off), one fused dispatch per
//! parameter tensor. The optimizer state (exp_avg, exp_avg_sq) lives on the GPU.

use std::collections::HashMap;

use crate::autograd::Grads;
use crate::error::{Error, Result};
use crate::ops::adam::{update, Update};
use crate::tensor::Tensor;

/// Adam hyperparameters; the defaults are PyTorch's with the paper's lr = 1e-3.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

/// Per-parameter state.
pub struct AdamState {
    pub exp_avg: Tensor,
    pub exp_avg_sq: Tensor,
}

/// The optimizer. Parameters are identified by tensor identity.
pub struct Adam {
    pub config: AdamConfig,
    /// Steps taken (PyTorch keeps one per parameter; all parameters step together here).
    pub step: u64,
    state: HashMap<u64, AdamState>,
    /// One flag per parameter tensor of the last step: non-zero where its gradient had a
    /// non-finite element.
    status: Option<Tensor>,
}

impl Adam {
    pub fn new(config: AdamConfig) -> Result<Adam> {
        let c = &config;
        if !(c.lr >= 0.0)
            || !(0.0..1.0).contains(&c.beta1)
            || !(0.0..1.0).contains(&c.beta2)
            || !(c.eps >= 0.0)
            || !(c.weight_decay >= 0.0)
        {
            return Err(Error::InvalidArgument(format!("Adam hyperparameters out of range: {c:?}")));
        }
        Ok(Adam { config, step: 0, state: HashMap::new(), status: None })
    }

    /// State of one parameter, if it has stepped.
    pub fn state(&self, param: &Tensor) -> Option<&AdamState> {
        self.state.get(&param.id())
    }

    /// Replaces the state of a parameter (resuming from a checkpoint).
    pub fn set_state(&mut self, param: &Tensor, state: AdamState) {
        self.state.insert(param.id(), state);
    }

    /// One update of every parameter that has a gradient in `grads` (others are skipped,
    /// as PyTorch skips parameters whose .grad is None). Records the dispatches only.
    pub fn step(&mut self, params: &[&Tensor], grads: &Grads) -> Result<()> {
        self.step_scaled(params, grads, &[])
    }

    /// [`Adam::step`] with parameter `i`'s learning rate multiplied by `rate_scales[i]`
    /// (PyTorch's parameter groups of other `lr`s; an empty slice scales nothing). A scale of
    /// 0 still advances the moments, as a group at lr 0 does.
    pub fn step_scaled(&mut self, params: &[&Tensor], grads: &Grads, rate_scales: &[f64]) -> Result<()> {
        if !rate_scales.is_empty() && rate_scales.len() != params.len() {
            return Err(Error::InvalidArgument(format!(
                "adam: {} rate scales for {} parameters",
                rate_scales.len(),
                params.len()
            )));
        }
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        let Some(first) = params.first() else { return Ok(()) };
        if self.status.as_ref().map(|s| s.numel()) != Some(params.len()) {
            self.status = Some(Tensor::from_slice(first.gpu(), &vec![0.0f32; params.len()], [params.len()])?);
        }
        let status = self.status.clone().expect("allocated above");
        crate::ops::elementwise::fill(&status, 0.0)?;
        for (slot, p) in params.iter().enumerate() {
            let Some(g) = grads.get(p) else { continue };
            if g.dims() != p.dims() {
                return Err(Error::shape("adam", format!("gradient {} for parameter {}", g.shape(), p.shape())));
            }
            if let std::collections::hash_map::Entry::Vacant(e) = self.state.entry(p.id()) {
                // Uploaded zeros: the state lives as long as the optimizer, so it is taken from
                // the upload buffers rather than from the kernel outputs a training step recycles.
                let zeros = vec![0.0f32; p.numel()];
                let s = AdamState {
                    exp_avg: Tensor::from_slice(p.gpu(), &zeros, p.shape().clone())?,
                    exp_avg_sq: Tensor::from_slice(p.gpu(), &zeros, p.shape().clone())?,
                };
                e.insert(s);
            }
            let s = &self.state[&p.id()];
            let hyper = Update {
                beta2: c.beta2 as f32,
                one_minus_beta1: (1.0 - c.beta1) as f32,
                one_minus_beta2: (1.0 - c.beta2) as f32,
                eps: c.eps as f32,
                weight_decay: c.weight_decay as f32,
                step_size: (c.lr * rate_scales.get(slot).copied().unwrap_or(1.0) / bc1) as f32,
                bias_correction2_sqrt: bc2.sqrt() as f32,
                kernel: crate::ops::adam::AdamKernel::Auto,
            };
            update(&hyper, slot, g, p, &s.exp_avg, &s.exp_avg_sq, &status)?;
        }
        Ok(())
    }
}

impl Adam {
    /// The flags of the last step (one per parameter tensor passed to [`Adam::step`], as
    /// f32-sized words; a non-zero bit pattern marks a non-finite gradient), to read back
    /// together with the loss. `None` before the first step.
    pub fn nonfinite_flags(&self) -> Option<&Tensor> {
        self.status.as_ref()
    }

    /// Indices (into the last step's parameter list) whose gradient had a non-finite element,
    /// from the bytes read back from [`Adam::nonfinite_flags`].
    pub fn nonfinite_indices(flag_bytes: &[u8]) -> Vec<usize> {
        flag_bytes
            .chunks_exact(4)
            .enumerate()
            .filter(|(_, w)| u32::from_le_bytes([w[0], w[1], w[2], w[3]]) != 0)
            .map(|(i, _)| i)
            .collect()
    }
}

pub mod reference {
    use super::AdamConfig;

    /// One PyTorch Adam step in f64 on flat arrays; `step` counts from 1.
    pub fn adam_step(c: &AdamConfig, step: u64, param: &mut [f64], grad: &[f64], m: &mut [f64], v: &mut [f64]) {
        let bc1 = 1.0 - c.beta1.powi(step as i32);
        let bc2 = 1.0 - c.beta2.powi(step as i32);
        for i in 0..param.len() {
            let g = grad[i] + c.weight_decay * param[i];
            m[i] += (1.0 - c.beta1) * (g - m[i]);
            v[i] = c.beta2 * v[i] + (1.0 - c.beta2) * g * g;
            let denom = v[i].sqrt() / bc2.sqrt() + c.eps;
            param[i] -= c.lr / bc1 * m[i] / denom;
        }
    }
}
