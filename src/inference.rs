//! Inference from files: load a checkpoint, prepare two images, predict their relative pose.

use std::path::Path;

use crate::data::images;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::{RelMobNet, RelativePose};
use crate::tensor::Tensor;
use crate::weights::{self, CheckpointInfo, LoadScope};

/// Input height when neither the user nor the checkpoint gives one (the paper's).
pub const DEFAULT_HEIGHT: usize = 270;

/// Loads a full RelMobNet checkpoint.
pub fn load_model(gpu: &Gpu, path: &Path) -> Result<(RelMobNet, CheckpointInfo)> {
    let mut model = RelMobNet::new(gpu, 0)?;
    let report = weights::load(gpu, &mut model, path, LoadScope::Full)?;
    Ok((model, report.info))
}

/// Uploads a prepared image as a [1, 3, H, W] tensor.
pub fn upload_image(gpu: &Gpu, image: &images::PreparedImage) -> Result<Tensor> {
    Tensor::from_slice(gpu, &image.data, [1, 3, image.height, image.width])
}

/// The relative pose from image 1 to image 2, both resized to `height`.
pub fn predict_files(
    gpu: &Gpu,
    model: &RelMobNet,
    image1: &Path,
    image2: &Path,
    height: usize,
) -> Result<RelativePose> {
    let a = images::load(image1, height)?;
    let b = images::load(image2, height)?;
    if (a.width, a.height) != (b.width, b.height) {
        return Err(Error::InvalidArgument(format!(
            "{} and {} have different aspect ratios ({}×{} and {}×{} at height {height}); the pair must match",
            image1.display(),
            image2.display(),
            a.width,
            a.height,
            b.width,
            b.height
        )));
    }
    model.predict(&upload_image(gpu, &a)?, &upload_image(gpu, &b)?)
}
