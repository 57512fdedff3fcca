//! MobileNetV3-Large `features`, exactly as torchvision's `mobilenet_v3_large().features`
//! (width 1.0, no dilation): the stem, fifteen inverted-residual blocks, and the 1×1 conv
//! 160 → 960. Any input of at least 32×32 works; the aspect ratio is kept.

use super::channel_major;
use super::layers::ConvBnAct;
use super::{join, Mode, Module, Slot};
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::ops::elementwise::{self, Activation};
use crate::ops::squeeze_excite;
use crate::rng::Rng;
use crate::tensor::Tensor;

/// One row of torchvision's `bneck_conf` table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockConfig {
    pub input: usize,
    pub kernel: usize,
    pub expanded: usize,
    pub output: usize,
    pub squeeze_excite: bool,
    /// Hard-swish ("HS") or ReLU ("RE").
    pub hardswish: bool,
    pub stride: usize,
}

const fn b(
    input: usize,
    kernel: usize,
    expanded: usize,
    output: usize,
    se: bool,
    hs: bool,
    stride: usize,
) -> BlockConfig {
    BlockConfig { input, kernel, expanded, output, squeeze_excite: se, hardswish: hs, stride }
}

/// torchvision's `_mobilenet_v3_conf("mobilenet_v3_large")` inverted-residual settings.
pub const MOBILENET_V3_LARGE: [BlockConfig; 15] = [
    b(16, 3, 16, 16, false, false, 1),
    b(16, 3, 64, 24, false, false, 2),
    b(24, 3, 72, 24, false, false, 1),
    b(24, 5, 72, 40, true, false, 2),
    b(40, 5, 120, 40, true, false, 1),
    b(40, 5, 120, 40, true, false, 1),
    b(40, 3, 240, 80, false, true, 2),
    b(80, 3, 200, 80, false, true, 1),
    b(80, 3, 184, 80, false, true, 1),
    b(80, 3, 184, 80, false, true, 1),
    b(80, 3, 480, 112, true, true, 1),
    b(112, 3, 672, 112, true, true, 1),
    b(112, 5, 672, 160, true, true, 2),
    b(160, 5, 960, 160, true, true, 1),
    b(160, 5, 960, 160, true, true, 1),
];

/// Channels of the last feature map.
pub const LAST_CHANNELS: usize = 960;

/// One inverted-residual block at a given input size: its configuration and the feature
/// map it reads (`h`×`w`) and writes (`oh`×`ow`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockShape {
    pub config: BlockConfig,
    pub h: usize,
    pub w: usize,
    pub oh: usize,
    pub ow: usize,
}

/// The backbone's feature-map sizes for one input size: the stem's output, every block,
/// and the last map (the one table the memory estimate and the FLOP count walk).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BackboneShapes {
    pub stem: (usize, usize),
    pub blocks: Vec<BlockShape>,
    pub last: (usize, usize),
}

/// [`BackboneShapes`] of an input of `height`×`width` (inputs too small for a layer give
/// 1×1 maps from there on; the model itself refuses them).
pub fn backbone_shapes(height: usize, width: usize) -> BackboneShapes {
    let out = |n: usize, k: usize, s: usize| crate::ops::conv::output_size(n, k, s, k / 2).unwrap_or(1);
    let stem = (out(height, 3, 2), out(width, 3, 2));
    let (mut h, mut w) = stem;
    let mut blocks = Vec::with_capacity(MOBILENET_V3_LARGE.len());
    for config in MOBILENET_V3_LARGE {
        let (oh, ow) = (out(h, config.kernel, config.stride), out(w, config.kernel, config.stride));
        blocks.push(BlockShape { config, h, w, oh, ow });
        (h, w) = (oh, ow);
    }
    BackboneShapes { stem, blocks, last: (h, w) }
}

/// torchvision's `_make_divisible(v, 8)`: round to a multiple of 8, never more than 10 % down.
pub fn make_divisible(v: f64, divisor: usize) -> usize {
    let d = divisor as f64;
    let mut new_v = (d).max(((v + d / 2.0) / d).floor() * d);
    if new_v < 0.9 * v {
        new_v += d;
    }
    new_v as usize
}

/// The squeeze-excite part of a block: fc1 [S, C, 1, 1] + bias, fc2 [C, S, 1, 1] + bias.
pub struct SqueezeExcite {
    pub fc1: super::Conv2d,
    pub fc2: super::Conv2d,
}

impl Module for SqueezeExcite {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        self.fc1.visit(&join(prefix, "fc1"), f);
        self.fc2.visit(&join(prefix, "fc2"), f);
    }
}

/// torchvision's `InvertedResidual`: [expand 1×1] → depthwise k×k → [squeeze-excite] →
/// project 1×1 (no activation), with a residual add when stride is 1 and channels match.
pub struct InvertedResidual {
    pub config: BlockConfig,
    pub expand: Option<ConvBnAct>,
    pub depthwise: ConvBnAct,
    pub se: Option<SqueezeExcite>,
    pub project: ConvBnAct,
}

impl InvertedResidual {
    pub fn new(gpu: &Gpu, rng: &mut Rng, c: BlockConfig) -> Result<InvertedResidual> {
        let act = if c.hardswish { Activation::Hardswish } else { Activation::Relu };
        let expand = if c.expanded != c.input {
            Some(ConvBnAct::new(gpu, rng, (c.input, c.expanded), 1, 1, 1, Some(act))?)
        } else {
            None
        };
        let depthwise = ConvBnAct::new(gpu, rng, (c.expanded, c.expanded), c.kernel, c.stride, c.expanded, Some(act))?;
        let se = if c.squeeze_excite {
            let squeeze = make_divisible(c.expanded as f64 / 4.0, 8);
            let one = crate::ops::conv::Conv2dConfig::default();
            Some(SqueezeExcite {
                fc1: super::Conv2d::new(gpu, rng, c.expanded, squeeze, 1, one, true)?,
                fc2: super::Conv2d::new(gpu, rng, squeeze, c.expanded, 1, one, true)?,
            })
        } else {
            None
        };
        let project = ConvBnAct::new(gpu, rng, (c.expanded, c.output), 1, 1, 1, None)?;
        Ok(InvertedResidual { config: c, expand, depthwise, se, project })
    }

    pub fn has_residual(&self) -> bool {
        self.config.stride == 1 && self.config.input == self.config.output
    }

    pub fn forward(&self, x: &Tensor, mode: Mode) -> Result<Tensor> {
        let y = self.forward_to_projection(x, mode)?;
        let y = self.project.forward(&y, mode)?;
        if self.has_residual() {
            return elementwise::add(&y, x);
        }
        Ok(y)
    }

    /// [`InvertedResidual::forward`] taking its input: at inference, where no one else holds
    /// x, the projection is added into x's elements in place (no separate pass for the skip
    /// connection; the same values).
    pub fn forward_owned(&self, x: Tensor, mode: Mode) -> Result<Tensor> {
        if !self.has_residual() || mode != Mode::Eval || crate::autograd::grad_enabled() {
            return self.forward(&x, mode);
        }
        let y = self.forward_to_projection(&x, mode)?;
        if x.is_sole_owner() && self.project.forward_add_into(&y, mode, &x)? {
            return Ok(x);
        }
        let y = self.project.forward(&y, mode)?;
        elementwise::add(&y, &x)
    }

    /// The block over a channel-major [C, N, H, W] tensor (inference, `channel_major.rs`).
    pub(super) fn forward_channel_major(&self, x: Tensor) -> Result<Tensor> {
        let mut y = match &self.expand {
            Some(e) => e.forward_channel_major(&x)?,
            None => x.clone(),
        };
        y = self.depthwise.depthwise_channel_major(&y)?;
        if let Some(se) = &self.se {
            y = channel_major::squeeze_excite(&y, &se.fc1, &se.fc2)?;
        }
        if !self.has_residual() {
            return self.project.forward_channel_major(&y);
        }
        if x.is_sole_owner() && self.project.add_into_channel_major(&y, &x)? {
            return Ok(x);
        }
        elementwise::add(&self.project.forward_channel_major(&y)?, &x)
    }

    /// Expansion, depthwise convolution and squeeze-excite: the projection's input.
    fn forward_to_projection(&self, x: &Tensor, mode: Mode) -> Result<Tensor> {
        let mut y = match &self.expand {
            Some(e) => e.forward(x, mode)?,
            None => x.clone(),
        };
        y = self.depthwise.forward(&y, mode)?;
        if let Some(se) = &self.se {
            let (b1, b2) = (se.fc1.bias.as_ref().unwrap(), se.fc2.bias.as_ref().unwrap());
            y = squeeze_excite::squeeze_excite(&y, &se.fc1.weight, b1, &se.fc2.weight, b2)?;
        }
        Ok(y)
    }
}

impl Module for InvertedResidual {
    /// torchvision numbers the block's layers in order: `block.0`, `block.1`, ...
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        let mut i = 0;
        let mut next = || {
            let name = join(prefix, &format!("block.{i}"));
            i += 1;
            name
        };
        if let Some(e) = &mut self.expand {
            e.visit(&next(), f);
        }
        self.depthwise.visit(&next(), f);
        if let Some(se) = &mut self.se {
            se.visit(&next(), f);
        }
        self.project.visit(&next(), f);
    }
}

/// `mobilenet_v3_large().features`: `features.0` the stem, `features.1`–`features.15` the
/// blocks, `features.16` the last 1×1 conv.
pub struct MobileNetV3Large {
    pub stem: ConvBnAct,
    pub blocks: Vec<InvertedResidual>,
    pub last: ConvBnAct,
    /// `features.0` up to `features.{fixed_prefix - 1}` (the stem is `features.0`, block i is
    /// `features.i`) run in evaluation mode without autograd in a training-mode forward too:
    /// they take no gradient and normalise by their running statistics, so their weights and
    /// statistics stay as they are and their output depends on the image alone. 0: none.
    pub fixed_prefix: usize,
}

/// How inference runs the stages whose planes are not whole texels (`forward_with`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LateStages {
    /// Channel-major ([C, N, H, W], `channel_major.rs`) in evaluation mode without autograd
    /// for more than one image, from the first block whose output plane is not a multiple of
    /// 4 pixels; else NCHW.
    #[default]
    Auto,
    /// NCHW throughout (the layout the channel-major path is tested against).
    Nchw,
}

/// The most `features.*` entries a fixed prefix can hold: the stem and every block (the last
/// 1×1 conv, `features.16`, always trains).
pub const FIXABLE: usize = 1 + MOBILENET_V3_LARGE.len();

/// The smallest input side torchvision's model accepts (five stride-2 stages).
pub const MIN_INPUT: usize = 32;

impl MobileNetV3Large {
    /// torchvision's initialisation from a seed: conv weights Kaiming-normal (fan-out),
    /// BatchNorm weight 1 and bias 0, SE biases 0.
    pub fn new(gpu: &Gpu, rng: &mut Rng) -> Result<MobileNetV3Large> {
        let stem = ConvBnAct::new(gpu, rng, (3, 16), 3, 2, 1, Some(Activation::Hardswish))?;
        let blocks =
            MOBILENET_V3_LARGE.iter().map(|c| InvertedResidual::new(gpu, rng, *c)).collect::<Result<Vec<_>>>()?;
        let last = ConvBnAct::new(gpu, rng, (160, LAST_CHANNELS), 1, 1, 1, Some(Activation::Hardswish))?;
        Ok(MobileNetV3Large { stem, blocks, last, fixed_prefix: 0 })
    }

    /// x [N, 3, H, W] → features [N, 960, H', W'].
    pub fn forward(&self, x: &Tensor, mode: Mode) -> Result<Tensor> {
        self.forward_with(x, mode, LateStages::Auto)
    }

    /// [`MobileNetV3Large::forward`] with the late stages' layout chosen (tests, benchmarks).
    pub fn forward_with(&self, x: &Tensor, mode: Mode, late: LateStages) -> Result<Tensor> {
        match x.dims() {
            [_, 3, h, w] if *h >= MIN_INPUT && *w >= MIN_INPUT => {}
            _ => {
                return Err(Error::shape(
                    "MobileNetV3Large",
                    format!("input must be [N, 3, H, W] with H, W ≥ {MIN_INPUT}, got {}", x.shape()),
                ))
            }
        }
        let (y, next) = match (mode, self.fixed_prefix.min(FIXABLE)) {
            (Mode::Train, k) if k > 0 => (self.prefix_forward(x)?, k),
            _ => (self.stem.forward(x, mode)?, 1),
        };
        self.forward_rest(y, next, mode, late)
    }

    /// The backbone from `features.k` on (1 ≤ k ≤ FIXABLE), x being that layer's input (what
    /// `features.0..k` gave, e.g. a fixed prefix's kept output): the whole forward's values
    /// from there.
    pub fn forward_from(&self, k: usize, x: &Tensor, mode: Mode) -> Result<Tensor> {
        let channels = match k {
            1..=15 => self.blocks[k - 1].config.input,
            16 => self.blocks[14].config.output,
            _ => return Err(Error::shape("MobileNetV3Large", format!("forward_from: no layer features.{k}"))),
        };
        match x.dims() {
            [_, c, h, w] if *c == channels && *h > 0 && *w > 0 => {}
            _ => {
                return Err(Error::shape(
                    "MobileNetV3Large",
                    format!("features.{k} takes [N, {channels}, H, W], got {}", x.shape()),
                ))
            }
        }
        self.forward_rest(x.clone(), k, mode, LateStages::Auto)
    }

    /// `features.k..` on y, the input of `features.k`: NCHW, then channel-major from the first
    /// block whose output plane is not a whole number of texels at inference (`LateStages`).
    fn forward_rest(&self, mut y: Tensor, k: usize, mode: Mode, late: LateStages) -> Result<Tensor> {
        let first = k - 1;
        let inference = mode == Mode::Eval && !crate::autograd::grad_enabled();
        let from = match late {
            LateStages::Auto if inference && y.dims()[0] > 1 => {
                self.first_unaligned_block(first, y.dims()[2], y.dims()[3]).max(first)
            }
            _ => self.blocks.len(),
        };
        for b in self.blocks.iter().take(from).skip(first) {
            y = b.forward_owned(y, mode)?;
        }
        if from == self.blocks.len() {
            return self.last.forward(&y, mode);
        }
        let mut y = channel_major::to_channel_major(&y)?;
        for b in &self.blocks[from..] {
            y = b.forward_channel_major(y)?;
        }
        channel_major::to_nchw(&self.last.forward_channel_major(&y)?)
    }

    /// The fixed prefix `features.0..K` (K = `fixed_prefix`, at least 1) on images x, in
    /// evaluation mode, recording no autograd graph: the input of `features.K`.
    pub fn prefix_forward(&self, x: &Tensor) -> Result<Tensor> {
        let k = self.fixed_prefix.min(FIXABLE);
        if k == 0 {
            return Err(Error::InvalidArgument("prefix_forward: the backbone has no fixed prefix".into()));
        }
        let _g = crate::autograd::no_grad();
        let mut y = self.stem.forward(x, Mode::Eval)?;
        for b in &self.blocks[..k - 1] {
            y = b.forward_owned(y, Mode::Eval)?;
        }
        Ok(y)
    }

    /// The batch norms outside the fixed prefix: the ones training and recalibration move.
    pub fn trained_batch_norms_mut(&mut self) -> Vec<&mut super::BatchNorm2d> {
        let fixed = self.fixed_prefix.min(FIXABLE);
        let mut v = Vec::new();
        if fixed == 0 {
            v.push(&mut self.stem.bn);
        }
        for b in self.blocks.iter_mut().skip(fixed.saturating_sub(1)) {
            if let Some(e) = &mut b.expand {
                v.push(&mut e.bn);
            }
            v.push(&mut b.depthwise.bn);
            v.push(&mut b.project.bn);
        }
        v.push(&mut self.last.bn);
        v
    }

    /// The first block from `first` on whose output plane is not a whole number of texels,
    /// `h`×`w` being block `first`'s input (6×11 is block 7's output at a 96×170 input; 17×30 at
    /// 270×480): from there on inference runs channel-major.
    fn first_unaligned_block(&self, first: usize, mut h: usize, mut w: usize) -> usize {
        for (j, b) in self.blocks.iter().enumerate().skip(first) {
            let c = b.config;
            let out = |n: usize| crate::ops::conv::output_size(n, c.kernel, c.stride, c.kernel / 2).unwrap_or(1);
            (h, w) = (out(h), out(w));
            if !(h * w).is_multiple_of(4) {
                return j;
            }
        }
        self.blocks.len()
    }

    /// Every BatchNorm layer, for recalibration and momentum changes.
    pub fn batch_norms_mut(&mut self) -> Vec<&mut super::BatchNorm2d> {
        let mut v = vec![&mut self.stem.bn];
        for b in &mut self.blocks {
            if let Some(e) = &mut b.expand {
                v.push(&mut e.bn);
            }
            v.push(&mut b.depthwise.bn);
            v.push(&mut b.project.bn);
        }
        v.push(&mut self.last.bn);
        v
    }
}

impl Module for MobileNetV3Large {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        self.stem.visit(&join(prefix, "0"), f);
        for (i, b) in self.blocks.iter_mut().enumerate() {
            b.visit(&join(prefix, &(i + 1).to_string()), f);
        }
        self.last.visit(&join(prefix, "16"), f);
    }
}

#[cfg(test)]
mod tests {
    use super::make_divisible;

    #[test]
    fn squeeze_channels_as_torchvision() {
        // expanded / 4 → make_divisible(·, 8) for the SE blocks of MobileNetV3-Large.
        for (expanded, squeeze) in [(72, 24), (120, 32), (480, 120), (672, 168), (960, 240)] {
            assert_eq!(make_divisible(expanded as f64 / 4.0, 8), squeeze, "expanded {expanded}");
        }
    }
}
