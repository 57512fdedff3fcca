//! `relmobnet predict`: the relative pose from one image to another with a trained checkpoint.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::inference;

/// `relmobnet predict`'s options.
#[derive(Args, Clone, Debug)]
pub struct PredictArgs {
    /// RelMobNet checkpoint (safetensors, PyTorch state_dict names).
    #[arg(long)]
    pub weights: PathBuf,
    /// Input height; images are resized to it keeping their aspect ratio.
    /// Default: the height the checkpoint was trained at, else 270.
    #[arg(long)]
    pub height: Option<usize>,
    /// Print one JSON object `{"translation":[x,y,z],"rotation":[w,x,y,z]}`.
    #[arg(long)]
    pub json: bool,
    /// GPU adapter name (substring); default RELMOBNET_ADAPTER, then the best available.
    #[arg(long)]
    pub adapter: Option<String>,
    pub img1: PathBuf,
    pub img2: PathBuf,
}

/// Loads the checkpoint, predicts, prints the pose (text or JSON).
pub fn predict(a: &PredictArgs) -> anyhow::Result<()> {
    let gpu = super::open_gpu(&a.adapter)?;
    let (model, info) =
        inference::load_model(&gpu, &a.weights).with_context(|| format!("loading weights {}", a.weights.display()))?;
    let height = a.height.or(info.input_height).unwrap_or(inference::DEFAULT_HEIGHT);
    let pose = inference::predict_files(&gpu, &model, &a.img1, &a.img2, height)?;
    let (t, q) = (pose.translation, pose.rotation);
    if a.json {
        println!("{{\"translation\":[{},{},{}],\"rotation\":[{},{},{},{}]}}", t[0], t[1], t[2], q[0], q[1], q[2], q[3]);
        return Ok(());
    }
    let units = info.translation_units.as_deref().unwrap_or("label units");
    println!("adapter:     {}", gpu.describe());
    println!("input:       height {height}");
    println!("translation: [{:.4}, {:.4}, {:.4}] ({units})", t[0], t[1], t[2]);
    println!("rotation:    [{:.5}, {:.5}, {:.5}, {:.5}] (unit quaternion w, x, y, z)", q[0], q[1], q[2], q[3]);
    Ok(())
}
