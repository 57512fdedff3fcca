//! The model's input convention, shared by the image reader (`data::images`) and the GPU
//! frame converter (`ops::frame`): ImageNet normalisation, the smallest side, the resize rule.

/// ImageNet statistics on [0, 1] RGB (torchvision's pretrained MobileNetV3).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The smallest image side the model accepts.
pub const MIN_SIDE: usize = 32;

/// Output width for a resize to `height` keeping the aspect ratio (torchvision's rule for
/// the long side: floor(size · long / short)).
pub fn resized_width(width: usize, height: usize, target_height: usize) -> usize {
    ((target_height as f64 * width as f64 / height as f64).floor() as usize).max(1)
}
