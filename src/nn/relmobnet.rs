//! RelMobNet (paper Section 3.2): one MobileNetV3-Large backbone shared by both images,
//! adaptive average pooling to 960 features per image, the concatenation
//! [f(image 1), f(image 2)] → 1920, and two parallel heads: translation
//! Linear(1920, 128) → ReLU → Linear(128, 3), rotation Linear(1920, 128) → ReLU →
//! Linear(128, 4) (a raw quaternion, normalised only when a pose is reported).
//!
//! Both images of every pair go through the backbone as one batch of 2B (all image-1s,
//! then all image-2s), so in training the batch-norm statistics cover all 2B images and the
//! running statistics move once per step. The PyTorch parity script does the same.

use super::layers::Linear;
use super::mobilenet::{MobileNetV3Large, LAST_CHANNELS};
use super::{join, Mode, Module, Slot};
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::ops::{elementwise, layout, pool};
use crate::rng::Rng;
use crate::tensor::Tensor;

/// Features per image after pooling.
pub const FEATURES: usize = LAST_CHANNELS;
const HIDDEN: usize = 128;

/// A relative pose: translation (the units of the training labels) and a unit quaternion
/// (w, x, y, z) with w ≥ 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativePose {
    pub translation: [f64; 3],
    pub rotation: [f64; 4],
}

impl RelativePose {
    /// From raw head outputs: the quaternion is normalised (and put in the w ≥ 0
    /// hemisphere); a zero quaternion becomes the identity.
    pub fn from_raw(t: &[f32], q: &[f32]) -> RelativePose {
        let mut r = [q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64];
        let norm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm > 0.0 && norm.is_finite() {
            let sign = if r[0] < 0.0 { -1.0 } else { 1.0 };
            r.iter_mut().for_each(|v| *v *= sign / norm);
        } else {
            r = [1.0, 0.0, 0.0, 0.0];
        }
        RelativePose { translation: [t[0] as f64, t[1] as f64, t[2] as f64], rotation: r }
    }
}

/// The two-head regressor on the siamese features.
pub struct PoseHead {
    pub fc1: Linear,
    pub fc2: Linear,
}

impl PoseHead {
    fn new(gpu: &Gpu, rng: &mut Rng, out: usize) -> Result<PoseHead> {
        Ok(PoseHead { fc1: Linear::new(gpu, rng, 2 * FEATURES, HIDDEN)?, fc2: Linear::new(gpu, rng, HIDDEN, out)? })
    }
    fn forward(&self, f: &Tensor) -> Result<Tensor> {
        self.fc2.forward(&elementwise::relu(&self.fc1.forward(f)?)?)
    }
}

impl Module for PoseHead {
    /// Named as `nn.Sequential(Linear, ReLU, Linear)`: `0` and `2`.
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        self.fc1.visit(&join(prefix, "0"), f);
        self.fc2.visit(&join(prefix, "2"), f);
    }
}

impl RelMobNet {
    /// Starts the heads' predictions at a given pose: the output layers' weights scaled by
    /// 0.1 and their biases set to (t, q). Training from scratch then starts at the label
    /// means (the mean-pose baseline) instead of PyTorch's random ±0.5 outputs, so the few
    /// steps of a short run go to learning the pose's variation rather than its offset.
    pub fn start_heads_at(&mut self, t: [f32; 3], q: [f32; 4]) -> Result<()> {
        for (layer, mean) in [(&mut self.t_head.fc2, &t[..]), (&mut self.q_head.fc2, &q[..])] {
            let w: Vec<f32> = layer.weight.to_vec()?.iter().map(|v| v * 0.1).collect();
            layer.weight =
                Tensor::from_slice(layer.weight.gpu(), &w, layer.weight.shape().clone())?.requires_grad_leaf();
            layer.bias = Tensor::from_slice(layer.bias.gpu(), mean, layer.bias.shape().clone())?.requires_grad_leaf();
        }
        Ok(())
    }

    /// Multiplies the translation head's output by `scale` (its output layer's weight and
    /// bias): stage 2 starts from stage 1's unit-length translations at the metric scale of
    /// its labels, which Adam's lr-sized steps would otherwise take hundreds of steps to reach.
    pub fn rescale_translation(&mut self, scale: f32) -> Result<()> {
        let layer = &mut self.t_head.fc2;
        for t in [&mut layer.weight, &mut layer.bias] {
            let v: Vec<f32> = t.to_vec()?.iter().map(|v| v * scale).collect();
            *t = Tensor::from_slice(t.gpu(), &v, t.shape().clone())?.requires_grad_leaf();
        }
        Ok(())
    }
}

/// The model: `features.*` (torchvision names), `t_head.*`, `q_head.*`.
pub struct RelMobNet {
    pub features: MobileNetV3Large,
    pub t_head: PoseHead,
    pub q_head: PoseHead,
}

/// Outputs of one forward pass.
pub struct RelMobNetOutput {
    /// [B, 3] raw translation.
    pub translation: Tensor,
    /// [B, 4] raw quaternion.
    pub rotation: Tensor,
    /// [B, 1920] concatenated pooled features.
    pub features: Tensor,
}

impl RelMobNet {
    /// A model initialised from a seed as torchvision and PyTorch do: the backbone with
    /// MobileNetV3's initialisation, the heads with PyTorch's default `nn.Linear` one.
    pub fn new(gpu: &Gpu, seed: u64) -> Result<RelMobNet> {
        let mut rng = Rng::new(seed);
        let features = MobileNetV3Large::new(gpu, &mut rng)?;
        let t_head = PoseHead::new(gpu, &mut rng, 3)?;
        let q_head = PoseHead::new(gpu, &mut rng, 4)?;
        Ok(RelMobNet { features, t_head, q_head })
    }

    /// img1, img2: [B, 3, H, W] normalised images of the same size.
    pub fn forward(&self, img1: &Tensor, img2: &Tensor, mode: Mode) -> Result<RelMobNetOutput> {
        if img1.dims() != img2.dims() {
            return Err(Error::shape(
                "RelMobNet",
                format!("image 1 {} and image 2 {} differ", img1.shape(), img2.shape()),
            ));
        }
        let both = layout::concat_batch(&[img1, img2])?;
        self.forward_stacked(&both, mode)
    }

    /// Both images already stacked as one [2B, 3, H, W] batch (image-1s first).
    pub fn forward_stacked(&self, both: &Tensor, mode: Mode) -> Result<RelMobNetOutput> {
        let two_b = both.dims()[0];
        if !two_b.is_multiple_of(2) {
            return Err(Error::shape(
                "RelMobNet",
                format!("a stacked pair batch needs an even batch size, got {}", both.shape()),
            ));
        }
        let b = two_b / 2;
        let f = self.features.forward(both, mode)?;
        let pooled = pool::adaptive_avg_pool2d(&f, 1, 1)?.reshape([two_b, FEATURES])?;
        // [f(image 1), f(image 2)]: rows 0..B and B..2B of the pooled features, side by side.
        let (f1, f2) = layout::split_rows(&pooled, b)?;
        let features = layout::concat(&[&f1, &f2])?;
        let (translation, rotation) = self.heads_forward(&features)?;
        Ok(RelMobNetOutput { translation, rotation, features })
    }

    /// The two heads on [B, 1920] pair features: (translation [B, 3], raw quaternion [B, 4]).
    pub fn heads_forward(&self, features: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((self.t_head.forward(features)?, self.q_head.forward(features)?))
    }

    /// Relative poses of a batch of pairs, in evaluation mode, recording no autograd graph.
    pub fn predict_batch(&self, img1: &Tensor, img2: &Tensor) -> Result<Vec<RelativePose>> {
        let _guard = crate::autograd::no_grad();
        let out = self.forward(img1, img2, Mode::Eval)?;
        let t = out.translation.to_vec()?;
        let q = out.rotation.to_vec()?;
        Ok(t.chunks(3).zip(q.chunks(4)).map(|(t, q)| RelativePose::from_raw(t, q)).collect())
    }

    /// Starts a one-pair prediction without blocking: the host polls its device and calls
    /// [`PendingPose::try_take`] until the pose is there.
    pub fn predict_async(&self, img1: &Tensor, img2: &Tensor) -> Result<PendingPose> {
        if img1.dims().first() != Some(&1) || img2.dims().first() != Some(&1) {
            return Err(crate::error::Error::shape(
                "predict_async",
                format!("takes one pair ([1, 3, H, W] each), got {} and {}", img1.shape(), img2.shape()),
            ));
        }
        let _guard = crate::autograd::no_grad();
        let out = self.forward(img1, img2, Mode::Eval)?;
        // One readback of both heads: [t | q] side by side.
        let both = layout::concat(&[&out.translation, &out.rotation])?;
        Ok(PendingPose { read: both.read_async()? })
    }

    /// The relative pose of one pair ([1, 3, H, W] or [3, H, W] each).
    pub fn predict(&self, img1: &Tensor, img2: &Tensor) -> Result<RelativePose> {
        let as_batch = |t: &Tensor| {
            if t.dims().len() == 3 {
                t.reshape([1, t.dims()[0], t.dims()[1], t.dims()[2]])
            } else {
                Ok(t.clone())
            }
        };
        let (a, b) = (as_batch(img1)?, as_batch(img2)?);
        if a.dims()[0] != 1 || b.dims()[0] != 1 {
            return Err(crate::error::Error::shape(
                "predict",
                format!("takes one pair (use predict_batch for more), got {} and {}", a.shape(), b.shape()),
            ));
        }
        self.predict_batch(&a, &b)?
            .into_iter()
            .next()
            .ok_or_else(|| crate::error::Error::InvalidArgument("predict: the model returned no pose".into()))
    }
}

/// A pose prediction in flight (see [`RelMobNet::predict_async`]).
pub struct PendingPose {
    read: crate::gpu::PendingRead,
}

impl PendingPose {
    /// The pose, once the GPU has finished; `None` before.
    pub fn try_take(&mut self) -> Option<Result<RelativePose>> {
        self.read.try_take().map(|r| {
            r.map(|bytes| {
                let v: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes);
                RelativePose::from_raw(&v[0..3], &v[3..7])
            })
        })
    }

    /// Blocks until the pose is there.
    pub fn wait(self) -> Result<RelativePose> {
        let v: Vec<f32> = bytemuck::pod_collect_to_vec(&self.read.wait()?);
        Ok(RelativePose::from_raw(&v[0..3], &v[3..7]))
    }
}

impl Module for RelMobNet {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        self.features.visit(&join(prefix, "features"), f);
        self.t_head.visit(&join(prefix, "t_head"), f);
        self.q_head.visit(&join(prefix, "q_head"), f);
    }
}
