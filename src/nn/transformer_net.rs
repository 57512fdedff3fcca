//! fast-neural-style's transformer network (Johnson et al. 2016) for inference: the network
//! the paper restyles its test images with. Three reflection-padded convolutions with
//! instance norm and ReLU (3 → 32 9×9, → 64 3×3/2, → 128 3×3/2), five residual blocks
//! (two 3×3 convolutions, instance norm, the identity added), two ×2 upsampling layers with
//! instance norm and ReLU (→ 64 → 32), and a 9×9 convolution to 3 channels. Pixels are in
//! [0, 255], in the channel order the weights were trained with.
//!
//! Two published layouts, loaded under their own `state_dict` names:
//! - [`Upsampling::Transposed`]: rrmina (iamRusty)/fast-neural-style-pytorch, the paper's
//!   weights (mosaic, starry, udnie): ConvTranspose2d(3, stride 2, padding 1, output
//!   padding 1); its scripts read and write images with OpenCV, so BGR.
//! - [`Upsampling::NearestConv`]: pytorch/examples' fast_neural_style: nearest ×2, then a
//!   reflection-padded 3×3 convolution; RGB.

use super::{join, Module, Slot};
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::ops::conv::transpose::{self as conv_transpose, ConvTranspose2dConfig};
use crate::ops::conv::{self, Conv2dConfig};
use crate::ops::instance_norm::{self, Epilogue};
use crate::ops::resample;
use crate::tensor::Tensor;

/// How the network doubles its resolution twice on the way out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Upsampling {
    /// ConvTranspose2d(k = 3, stride 2, padding 1, output_padding 1) (rrmina's layout).
    Transposed,
    /// Nearest ×2, reflection pad 1, Conv2d 3×3 (pytorch/examples' layout).
    NearestConv,
}

/// The order of the three input and output channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChannelOrder {
    Rgb,
    Bgr,
}

impl ChannelOrder {
    pub fn parse(s: &str) -> Option<ChannelOrder> {
        match s.to_ascii_lowercase().as_str() {
            "rgb" => Some(ChannelOrder::Rgb),
            "bgr" => Some(ChannelOrder::Bgr),
            _ => None,
        }
    }
}

/// One convolution of the network with its instance norm (γ, β) when it has one.
struct StyleLayer {
    conv_name: String,
    norm_name: Option<String>,
    weight: Tensor,
    bias: Tensor,
    norm: Option<(Tensor, Tensor)>,
    k: usize,
    stride: usize,
    /// How an upsampling layer doubles its input; `None` for the others.
    up: Option<Upsampling>,
}

impl StyleLayer {
    /// Zero weights; a `Transposed` layer's weight is [Cin, Cout, k, k] and its stride 2.
    fn new(
        gpu: &Gpu,
        names: (String, Option<String>),
        (cin, cout, k, stride): (usize, usize, usize, usize),
        up: Option<Upsampling>,
    ) -> Result<Self> {
        let zeros = |shape: &[usize]| Tensor::zeros(gpu, shape.to_vec());
        let norm = match names.1 {
            Some(_) => Some((zeros(&[cout])?, zeros(&[cout])?)),
            None => None,
        };
        let transposed = up == Some(Upsampling::Transposed);
        let weight = if transposed { zeros(&[cin, cout, k, k])? } else { zeros(&[cout, cin, k, k])? };
        Ok(StyleLayer {
            conv_name: names.0,
            norm_name: names.1,
            weight,
            bias: zeros(&[cout])?,
            norm,
            k,
            stride: if transposed { 2 } else { stride },
            up,
        })
    }

    /// conv → instance norm → ReLU or + residual (whichever the layer has).
    fn forward(&self, x: &Tensor, relu: bool, residual: Option<&Tensor>) -> Result<Tensor> {
        let y = if self.up == Some(Upsampling::Transposed) {
            let cfg = ConvTranspose2dConfig { stride: self.stride, padding: self.k / 2, output_padding: 1 };
            conv_transpose::conv_transpose2d(x, &self.weight, Some(&self.bias), cfg)?
        } else {
            let x = if self.up.is_some() { resample::upsample_nearest2d(x, 2)? } else { x.clone() };
            let padded = resample::reflection_pad2d(&x, self.k / 2)?;
            let cfg = Conv2dConfig { stride: self.stride, padding: 0, groups: 1 };
            conv::conv2d(&padded, &self.weight, Some(&self.bias), cfg)?
        };
        match &self.norm {
            Some((g, b)) => instance_norm::instance_norm(&y, g, b, instance_norm::EPS, Epilogue { relu, residual }),
            None => Ok(y),
        }
    }
}

impl Module for StyleLayer {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        let conv = join(prefix, &self.conv_name);
        f(join(&conv, "weight"), Slot::Buffer(&mut self.weight));
        f(join(&conv, "bias"), Slot::Buffer(&mut self.bias));
        if let (Some(name), Some((g, b))) = (&self.norm_name, &mut self.norm) {
            let norm = join(prefix, name);
            f(join(&norm, "weight"), Slot::Buffer(g));
            f(join(&norm, "bias"), Slot::Buffer(b));
        }
    }
}

/// The network: 16 layers in `state_dict` order.
pub struct TransformerNet {
    pub upsampling: Upsampling,
    pub channel_order: ChannelOrder,
    layers: Vec<StyleLayer>,
}

const RESIDUAL_BLOCKS: usize = 5;
/// The layers' places in `state_dict` order: 3 down, 2 per residual block, 2 up, the output.
const DOWN: std::ops::Range<usize> = 0..3;
const RESIDUAL: std::ops::Range<usize> = 3..3 + 2 * RESIDUAL_BLOCKS;
const UP: std::ops::Range<usize> = RESIDUAL.end..RESIDUAL.end + 2;
const OUTPUT: usize = UP.end;

/// (conv prefix, norm prefix) of every layer under the layout's own names.
fn layer_names(kind: Upsampling) -> Vec<(String, Option<String>)> {
    let s = |v: &str| v.to_string();
    match kind {
        Upsampling::Transposed => {
            let mut v: Vec<_> = [0, 2, 4]
                .iter()
                .map(|i| (format!("ConvBlock.{i}.conv_layer"), Some(format!("ConvBlock.{i}.norm_layer"))))
                .collect();
            for b in 0..RESIDUAL_BLOCKS {
                for c in [1, 2] {
                    let p = format!("ResidualBlock.{b}.conv{c}");
                    v.push((format!("{p}.conv_layer"), Some(format!("{p}.norm_layer"))));
                }
            }
            v.push((s("DeconvBlock.0.conv_transpose"), Some(s("DeconvBlock.0.norm_layer"))));
            v.push((s("DeconvBlock.2.conv_transpose"), Some(s("DeconvBlock.2.norm_layer"))));
            v.push((s("DeconvBlock.4.conv_layer"), None));
            v
        }
        Upsampling::NearestConv => {
            let mut v: Vec<_> = (1..=3).map(|i| (format!("conv{i}.conv2d"), Some(format!("in{i}")))).collect();
            for b in 1..=RESIDUAL_BLOCKS {
                for c in [1, 2] {
                    v.push((format!("res{b}.conv{c}.conv2d"), Some(format!("res{b}.in{c}"))));
                }
            }
            v.push((s("deconv1.conv2d"), Some(s("in4"))));
            v.push((s("deconv2.conv2d"), Some(s("in5"))));
            v.push((s("deconv3.conv2d"), None));
            v
        }
    }
}

/// (cin, cout, k, stride) of every layer.
fn layer_shapes() -> Vec<(usize, usize, usize, usize)> {
    let mut v = vec![(3, 32, 9, 1), (32, 64, 3, 2), (64, 128, 3, 2)];
    v.extend(std::iter::repeat_n((128, 128, 3, 1), 2 * RESIDUAL_BLOCKS));
    v.extend([(128, 64, 3, 1), (64, 32, 3, 1), (32, 3, 9, 1)]);
    v
}

impl TransformerNet {
    /// The network with zero weights (to be loaded).
    pub fn new(gpu: &Gpu, upsampling: Upsampling, channel_order: ChannelOrder) -> Result<TransformerNet> {
        let mut layers = Vec::new();
        for (i, (names, shape)) in layer_names(upsampling).into_iter().zip(layer_shapes()).enumerate() {
            layers.push(StyleLayer::new(gpu, names, shape, UP.contains(&i).then_some(upsampling))?);
        }
        Ok(TransformerNet { upsampling, channel_order, layers })
    }

    /// [N, 3, H, W] in [0, 255] → [N, 3, H', W'] with H' = 4·⌈H/4⌉-ish (each stride-2 layer
    /// rounds up); the caller crops. H and W must be at least 5 (the 9×9 layers' padding).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let _no_grad = crate::autograd::no_grad();
        let l = &self.layers;
        let mut y = x.clone();
        for layer in &l[DOWN] {
            y = layer.forward(&y, true, None)?;
        }
        for block in l[RESIDUAL].chunks(2) {
            let h = block[0].forward(&y, true, None)?;
            y = block[1].forward(&h, false, Some(&y))?;
        }
        for layer in &l[UP] {
            y = layer.forward(&y, true, None)?;
        }
        l[OUTPUT].forward(&y, false, None)
    }
}

impl TransformerNet {
    /// Restyles one interleaved RGB8 image: in the network's channel order and [0, 255],
    /// through the network, cropped back to width × height, rounded and clamped.
    pub fn stylize_rgb8(&self, gpu: &Gpu, rgb: &[u8], width: usize, height: usize) -> Result<Vec<u8>> {
        if rgb.len() != width * height * 3 {
            return Err(Error::InvalidArgument(format!(
                "stylize: {} bytes for a {width}×{height} RGB image",
                rgb.len()
            )));
        }
        let plane = width * height;
        let source = self.channel_sources();
        let mut chw = vec![0f32; 3 * plane];
        for (c, &src) in source.iter().enumerate() {
            for (i, v) in chw[c * plane..(c + 1) * plane].iter_mut().enumerate() {
                *v = rgb[3 * i + src] as f32;
            }
        }
        let x = Tensor::from_slice(gpu, &chw, [1, 3, height, width])?;
        let y = self.forward(&x)?;
        let (oh, ow) = (y.dims()[2], y.dims()[3]);
        let out = y.to_vec()?;
        let mut pixels = vec![0u8; 3 * plane];
        for (c, &dst) in source.iter().enumerate() {
            for yy in 0..height.min(oh) {
                for xx in 0..width.min(ow) {
                    let v = out[(c * oh + yy) * ow + xx];
                    pixels[3 * (yy * width + xx) + dst] = v.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        Ok(pixels)
    }

    /// For each network channel, the RGB channel it reads and writes.
    fn channel_sources(&self) -> [usize; 3] {
        match self.channel_order {
            ChannelOrder::Rgb => [0, 1, 2],
            ChannelOrder::Bgr => [2, 1, 0],
        }
    }
}

impl Module for TransformerNet {
    fn visit<'a>(&'a mut self, prefix: &str, f: &mut dyn FnMut(String, Slot<'a>)) {
        for layer in &mut self.layers {
            layer.visit(prefix, f);
        }
    }
}

/// The layout a safetensors file's names belong to.
pub fn detect_layout(path: &std::path::Path, names: &[&str]) -> Result<Upsampling> {
    if names.contains(&"DeconvBlock.0.conv_transpose.weight") {
        Ok(Upsampling::Transposed)
    } else if names.contains(&"deconv1.conv2d.weight") {
        Ok(Upsampling::NearestConv)
    } else {
        Err(Error::Format {
            path: path.to_path_buf(),
            message:
                "is not a fast-neural-style transformer network: it has neither DeconvBlock.0.conv_transpose.weight \
                      (rrmina/fast-neural-style-pytorch) nor deconv1.conv2d.weight (pytorch/examples); convert a .pth \
                      with weights/convert_fast_neural_style.py"
                    .into(),
        })
    }
}
