//! The built-in synthetic scene, the default data: a small town square (paved ground, a
//! fountain, building façades with procedural bricks, windows, doors and signs, and sky),
//! ray-cast on the CPU with a pinhole camera (FOV 61.9°) along hand-held-video-like
//! trajectories, written in exactly the Cambridge Landmarks format (both label files,
//! `seqN/frameXXXXX.png`, the same pose convention), so the whole pipeline runs with no
//! download. Deterministic for a seed.
//!
//! World: z up, the square spans x ∈ [0, 35], y ∈ [0, 25] metres (Shop Façade's extent).

use std::path::Path;

use crate::data::cambridge::{write_labels, Frame};
use crate::error::{Error, Result};
use crate::pose::CAMBRIDGE_FOV_DEG;
use crate::rng::Rng;

mod motion;
mod style;
mod world;
pub use motion::*;
pub use style::*;
pub use world::*;

/// Size and content of a synthetic scene.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    pub seed: u64,
    pub width: usize,
    pub height: usize,
    pub train_sequences: usize,
    pub test_sequences: usize,
    pub frames_per_sequence: usize,
    /// Supersampling per axis (2 = 4 rays per pixel) against aliasing.
    pub supersample: usize,
    pub motion: Motion,
    /// Which square: 0 the built-in one, others generated ([`World::generated`]).
    pub world: u64,
    /// The look it is rendered in (the geometry and the poses do not change with it).
    pub style: Style,
    /// Render the training split's images too; without them the folder is a styled test
    /// set: both label files, the test images only.
    pub render_train: bool,
}

/// The built-in scene's default split: many short walks (3 600 training frames), so the
/// training set covers many headings, turns and viewpoints, and the test walks (20 of them,
/// 4 800 pairs by RPNet's rule) are other walks, enough that one run's median is not inside
/// the spread of the test sample.
pub const DEFAULT_TRAIN_SEQUENCES: usize = 120;
pub const DEFAULT_TEST_SEQUENCES: usize = 20;
pub const DEFAULT_FRAMES_PER_SEQUENCE: usize = 30;

/// Where the main job keeps the built-in scene rendered at a training height: `data/synth-WxH`.
pub fn default_dir(height: usize) -> std::path::PathBuf {
    let c = SynthConfig::at_height(height);
    std::path::PathBuf::from(format!("data/synth-{}x{}", c.width, c.height))
}

impl SynthConfig {
    /// The built-in scene rendered at a training height (16:9, so no resizing on load).
    pub fn at_height(height: usize) -> SynthConfig {
        SynthConfig { width: height * 16 / 9, height, ..SynthConfig::default() }
    }
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            seed: 2022,
            width: 480,
            height: 270,
            train_sequences: DEFAULT_TRAIN_SEQUENCES,
            test_sequences: DEFAULT_TEST_SEQUENCES,
            frames_per_sequence: DEFAULT_FRAMES_PER_SEQUENCE,
            supersample: 2,
            motion: Motion::Walk,
            world: 0,
            style: Style::Original,
            render_train: true,
        }
    }
}

/// Renders a scene into `dir` unless it holds this very scene already (its README.txt, which
/// names every setting, is the one `config` writes): into `dir.partial` first, renamed when
/// complete, so an interrupted render never looks like a scene. A folder rendered with other
/// settings (an earlier built-in scene) is replaced once the new render is complete. Returns
/// the frames written, or `None` when `dir` already held the scene.
pub fn write_scene_once(dir: &Path, config: &SynthConfig) -> Result<Option<(Vec<Frame>, Vec<Frame>)>> {
    if is_rendered(dir, config) {
        return Ok(None);
    }
    let tmp = std::path::PathBuf::from(format!("{}.partial", dir.display()));
    let _ = std::fs::remove_dir_all(&tmp);
    let frames = write_scene(&tmp, config)?;
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(crate::fs::io_err(dir))?;
    }
    std::fs::rename(&tmp, dir).map_err(crate::fs::io_err(dir))?;
    Ok(Some(frames))
}

/// Whether `dir` holds the complete scene `config` renders.
pub fn is_rendered(dir: &Path, config: &SynthConfig) -> bool {
    dir.join("dataset_test.txt").is_file()
        && std::fs::read_to_string(dir.join("README.txt")).is_ok_and(|r| r == scene_readme(config))
}

/// The README.txt of a rendered scene: every setting that makes it.
fn scene_readme(config: &SynthConfig) -> String {
    let total = config.train_sequences + config.test_sequences;
    format!(
        "Synthetic town square {} rendered by `relmobnet synth` (seed {}, {}×{}, FOV {CAMBRIDGE_FOV_DEG}°, {:?}, style {}{}).\n\
         Cambridge Landmarks format: camera centre X Y Z (metres, z up) and the world-to-camera quaternion W P Q R.\n\
         Training sequences: seq1..seq{}; test sequences: seq{}..seq{}.\n",
        config.world,
        config.seed,
        config.width,
        config.height,
        config.motion,
        config.style.name(),
        if config.render_train { "" } else { "; test images only: a styled test set" },
        config.train_sequences,
        config.train_sequences + 1,
        total
    )
}

/// Renders and writes a scene: `seqN/frameXXXXX.png`, `dataset_train.txt`,
/// `dataset_test.txt`. Sequences 1..=train are the training split, the rest the test split.
pub fn write_scene(out: &Path, config: &SynthConfig) -> Result<(Vec<Frame>, Vec<Frame>)> {
    let mut rng = Rng::new(config.seed);
    let world = config.style.apply(&World::generated(config.world));
    let (mut train, mut test) = (Vec::new(), Vec::new());
    let total = config.train_sequences + config.test_sequences;
    for seq in 1..=total {
        let dir = out.join(format!("seq{seq}"));
        if seq > config.train_sequences || config.render_train {
            std::fs::create_dir_all(&dir).map_err(|source| Error::Io { path: dir.clone(), source })?;
        }
        let poses = match config.motion {
            Motion::Walk => walk(&world, &mut rng, config.frames_per_sequence),
            Motion::Wander => wander(&world, &mut rng, config.frames_per_sequence),
            Motion::Turn => turning(&world, &mut rng, config.frames_per_sequence),
        };
        for (i, pose) in poses.iter().enumerate() {
            let name = format!("seq{seq}/frame{:05}.png", i + 1);
            let frame = Frame { name: name.clone(), sequence: format!("seq{seq}"), pose: *pose };
            if seq <= config.train_sequences && !config.render_train {
                train.push(frame);
                continue;
            }
            let path = out.join(&name);
            let pixels = world.render(pose, config.width, config.height, config.supersample);
            let img = image::RgbImage::from_raw(config.width as u32, config.height as u32, pixels)
                .expect("buffer size matches");
            let mut bytes = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
                .map_err(|e| Error::Format { path: path.clone(), message: format!("encoding PNG: {e}") })?;
            crate::fs::write_atomically(&path, &bytes)?;
            if seq <= config.train_sequences {
                train.push(frame);
            } else {
                test.push(frame);
            }
        }
    }
    write_labels(&out.join("dataset_train.txt"), &train)?;
    write_labels(&out.join("dataset_test.txt"), &test)?;
    let readme = scene_readme(config);
    crate::fs::write_atomically(&out.join("README.txt"), readme.as_bytes())?;
    Ok((train, test))
}
