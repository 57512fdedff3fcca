//! `relmobnet stylize`: a scene's test images restyled by a fast-neural-style network, as the
//! paper's texture-invariance test sets are made. The output is a scene in the Cambridge
//! format with the same label files and pair lists, byte for byte, and every test image
//! restyled under its own name, so `relmobnet eval --data OUT` runs on it unchanged. Training
//! images are not written (evaluation does not read them).
//!
//! The work goes into `OUT.partial` with a manifest of its settings and is renamed when every
//! image is there; a rerun with the same settings continues where an interrupted one stopped
//! (each image is written atomically, so an image present is complete).

use std::path::{Path, PathBuf};

use crate::data::cambridge::{ReadOptions, Scene};
use crate::data::images;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::TransformerNet;

/// Files copied unchanged: the labels and every pair list a scene may carry.
const COPIED: &[&str] = &[
    "dataset_train.txt",
    "dataset_test.txt",
    "train_set.txt",
    "validation_set.txt",
    "test_set.txt",
    "train_pairs.txt",
    "test_pairs.txt",
];
const MANIFEST: &str = "stylize.json";

#[derive(clap::Args, Debug, Clone)]
pub struct StylizeArgs {
    /// The style network (safetensors from weights/convert_fast_neural_style.py).
    #[arg(long)]
    pub weights: PathBuf,
    /// The scene whose test split is restyled (Cambridge format).
    #[arg(long)]
    pub data: PathBuf,
    /// Output scene folder (refused if it exists and is not empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Restyle at this height (aspect ratio kept) instead of each image's own size: the
    /// network's cost grows with the pixel count (~25 GFLOP per 100 000 pixels).
    #[arg(long)]
    pub height: Option<usize>,
    /// GPU adapter name (substring); default RELMOBNET_ADAPTER, then the best available.
    #[arg(long)]
    pub adapter: Option<String>,
}

/// What a run wrote.
#[derive(Debug, PartialEq, Eq)]
pub struct StylizeSummary {
    pub written: usize,
    /// Images an interrupted run with the same settings had already written.
    pub resumed: usize,
}

/// The settings a partial output was made with; a resume needs the same.
fn manifest(a: &StylizeArgs, weights_bytes: &[u8]) -> String {
    let hash =
        weights_bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    let name = a.weights.file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned());
    serde_json::json!({
        "source_scene": a.data.display().to_string(),
        "weights": name,
        "weights_fnv1a64": format!("{hash:016x}"),
        "height": a.height,
    })
    .to_string()
}

/// `OUT.partial`, fresh or (same manifest) resumed.
fn open_partial(a: &StylizeArgs, manifest: &str) -> Result<PathBuf> {
    let partial = PathBuf::from(format!("{}.partial", a.out.display()));
    let manifest_path = partial.join(MANIFEST);
    if partial.exists() {
        let old = std::fs::read_to_string(&manifest_path).unwrap_or_default();
        if old.trim() != manifest {
            return Err(Error::InvalidArgument(format!(
                "{} holds an unfinished restyle with other settings (or none); delete it or choose another --out",
                partial.display()
            )));
        }
    } else {
        std::fs::create_dir_all(&partial).map_err(crate::fs::io_err(&partial))?;
        crate::fs::write_atomically(&manifest_path, manifest.as_bytes())?;
    }
    Ok(partial)
}

/// The image format a test image is written back in (its own).
fn format_of(name: &str) -> Result<image::ImageFormat> {
    match Path::new(name).extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("png") => Ok(image::ImageFormat::Png),
        Some("jpg" | "jpeg") => Ok(image::ImageFormat::Jpeg),
        _ => Err(Error::InvalidArgument(format!("{name}: stylize writes PNG or JPEG test images only"))),
    }
}

/// Decodes, optionally resizes, restyles and encodes one image.
fn restyle_one(
    gpu: &Gpu,
    net: &TransformerNet,
    src: &Path,
    height: Option<usize>,
    fmt: image::ImageFormat,
) -> Result<Vec<u8>> {
    let (rgb, mut w, mut h) = images::decode(src)?;
    let rgb = match height {
        Some(th) if th != h => {
            let tw = images::resized_width(w, h, th);
            let resized = images::resize_rgb(&rgb, w, h, tw, th);
            (w, h) = (tw, th);
            resized
        }
        _ => rgb,
    };
    let rgb8: Vec<u8> = rgb.iter().map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8).collect();
    let styled = net.stylize_rgb8(gpu, &rgb8, w, h)?;
    let img = image::RgbImage::from_raw(w as u32, h as u32, styled).expect("stylize_rgb8 returns w·h·3 bytes");
    let mut bytes = Vec::new();
    let encoded = match fmt {
        image::ImageFormat::Jpeg => {
            img.write_with_encoder(image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95))
        }
        _ => img.write_to(&mut std::io::Cursor::new(&mut bytes), fmt),
    };
    encoded
        .map_err(|e| Error::Format { path: src.to_path_buf(), message: format!("encoding the restyled image: {e}") })?;
    Ok(bytes)
}

/// Restyles the test split of `a.data` into `a.out`.
pub fn stylize(a: &StylizeArgs) -> Result<StylizeSummary> {
    if let Some(h) = a.height {
        if h < images::MIN_SIDE {
            return Err(Error::InvalidArgument(format!("--height {h} is below the minimum of {}", images::MIN_SIDE)));
        }
    }
    crate::fs::require_empty_output(&a.out, "choose a new folder")?;
    let scene = Scene::open(&a.data, ReadOptions::default())?;
    let mut names: Vec<&str> = scene.test.iter().map(|f| f.name.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    let formats = names.iter().map(|n| format_of(n)).collect::<Result<Vec<_>>>()?;
    for n in &names {
        let p = a.data.join(n);
        if !p.is_file() {
            return Err(Error::Format { path: p, message: "test image listed in dataset_test.txt is missing".into() });
        }
    }
    let weights_bytes = std::fs::read(&a.weights).map_err(crate::fs::io_err(&a.weights))?;
    let gpu = super::open_gpu(&a.adapter)?;
    let net = crate::weights::load_style_network(&gpu, &a.weights)?;
    let partial = open_partial(a, &manifest(a, &weights_bytes))?;
    for f in COPIED.iter().filter(|f| a.data.join(f).is_file()) {
        let bytes = std::fs::read(a.data.join(f)).map_err(crate::fs::io_err(&a.data.join(f)))?;
        crate::fs::write_atomically(&partial.join(f), &bytes)?;
    }
    let (mut summary, start) = (StylizeSummary { written: 0, resumed: 0 }, std::time::Instant::now());
    for (i, (name, fmt)) in names.iter().zip(formats).enumerate() {
        let dst = partial.join(name);
        if dst.is_file() {
            summary.resumed += 1;
            continue;
        }
        if let Some(dir) = dst.parent() {
            std::fs::create_dir_all(dir).map_err(crate::fs::io_err(dir))?;
        }
        let bytes = restyle_one(&gpu, &net, &a.data.join(name), a.height, fmt)?;
        crate::fs::write_atomically(&dst, &bytes)?;
        summary.written += 1;
        if summary.written % 20 == 0 || i + 1 == names.len() {
            let per = start.elapsed().as_secs_f64() / summary.written as f64;
            eprintln!("stylize: {}/{} images ({per:.2} s each)", i + 1, names.len());
        }
    }
    std::fs::rename(&partial, &a.out).map_err(crate::fs::io_err(&a.out))?;
    Ok(summary)
}

/// `relmobnet stylize`: restyles and says what it wrote.
pub fn run(a: &StylizeArgs) -> Result<()> {
    let s = stylize(a)?;
    let resumed = match s.resumed {
        0 => String::new(),
        n => format!(" ({n} already there from an interrupted run)"),
    };
    println!("wrote {} restyled test images{resumed} to {}", s.written, a.out.display());
    Ok(())
}
