//! `relmobnet import-colmap`: a COLMAP sparse model (text or binary) as a Cambridge-format
//! scene with consecutive-frame pairs, re-referenced to the first frame and scaled.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::data::colmap;

/// `relmobnet import-colmap`'s options.
#[derive(Args, Clone, Debug)]
pub struct ImportColmapArgs {
    /// The model folder, e.g. DIR/sparse/0 (cameras + images, .txt or .bin).
    #[arg(long)]
    pub model: PathBuf,
    /// The folder of the images the model was built from.
    #[arg(long)]
    pub images: PathBuf,
    /// Output scene folder (refused if it exists and is not empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Multiply translations by this factor (COLMAP models have no metric scale).
    #[arg(long, conflicts_with = "known_distance")]
    pub scale: Option<f64>,
    /// IMG_A IMG_B METRES: the distance between two images' camera centres in metres.
    #[arg(long, num_args = 3, value_names = ["IMG_A", "IMG_B", "METRES"])]
    pub known_distance: Option<Vec<String>>,
    /// Fraction of the frames (the last ones, in name order) used as the test split.
    #[arg(long, default_value_t = 0.3)]
    pub test_fraction: f64,
}

/// The scale the options ask for (COLMAP's own units, with a warning, where none is given).
fn scale_of(a: &ImportColmapArgs) -> anyhow::Result<colmap::Scale> {
    Ok(match (a.scale, &a.known_distance) {
        (Some(f), _) => colmap::Scale::Factor { factor: f, units: "m".into() },
        (None, Some(v)) => colmap::Scale::KnownDistance {
            first: v[0].clone(),
            second: v[1].clone(),
            metres: v[2].parse().with_context(|| format!("--known-distance: {:?} is not a number of metres", v[2]))?,
        },
        (None, None) => {
            eprintln!("no --scale or --known-distance: translations stay in COLMAP's arbitrary units");
            colmap::Scale::Factor { factor: 1.0, units: "colmap".into() }
        }
    })
}

/// Checks the options, reads the model, writes the scene, says what it wrote.
pub fn import_colmap(a: &ImportColmapArgs) -> anyhow::Result<()> {
    let test_fraction = a.test_fraction;
    anyhow::ensure!(
        test_fraction > 0.0 && test_fraction < 1.0,
        "--test-fraction must be between 0 and 1 (got {test_fraction})"
    );
    crate::fs::require_empty_output(&a.out, "choose a new folder")?;
    let scale = scale_of(a)?;
    let (_, imgs) = colmap::read_model(&a.model)?;
    let (imgs, units) = colmap::rereference(imgs, &scale)?;
    let test_start = colmap::test_split_start(imgs.len(), test_fraction)
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.model.display()))?;
    let s = colmap::write_scene(&imgs, &a.images, &a.out, test_start, &units)?;
    println!(
        "wrote {} training and {} test frames (translations in {}) to {}",
        s.train_frames,
        s.test_frames,
        s.units,
        a.out.display()
    );
    Ok(())
}
