//! The built-in synthetic scene, the default data: a small town square (paved ground, a
//! fountain, building façades with procedural bricks, windows, doors and signs, and sky),
//! ray-cast on the CPU with a pinhole camera (FOV 61.9°) along hand-held-video-like
//! trajectories, written in exactly the Cambridge Landmarks format (both label files,
//! `seqN/frameXXXXX.png`, the same pose convention), so the whole pipeline runs with no
//! download. Deterministic for a seed.
//!
//! World: z up, the square spans x ∈ [0, 35], y ∈ [0, 25] metres (Shop Façade's extent).

use std::path::Path;

use glam::DVec3;

use crate::data::cambridge::{write_labels, Frame};
use crate::error::{Error, Result};
use crate::pose::{CameraPose, CAMBRIDGE_FOV_DEG};
use crate::rng::Rng;

mod world;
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
}

/// How the camera moves along a sequence.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Motion {
    /// Hand-held walks: drifting headings, panning, bobbing (the default data).
    #[default]
    Walk,
    /// Standing at one spot and turning: every pair's relative pose is a pure rotation that
    /// the image content alone fixes (a pretraining task for rotation).
    Turn,
}

/// The built-in scene's default split: many short walks, so the training set covers many
/// headings, turns and viewpoints, and the test walks are other walks.
pub const DEFAULT_TRAIN_SEQUENCES: usize = 32;
pub const DEFAULT_TEST_SEQUENCES: usize = 8;
pub const DEFAULT_FRAMES_PER_SEQUENCE: usize = 30;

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
        }
    }
}

/// Whether a camera centre keeps `margin` metres from the façades and the fountain.
fn walkable(world: &World, p: DVec3, margin: f64) -> bool {
    let inside = p.x > margin && p.x < SQUARE_X - margin && p.y > margin && p.y < SQUARE_Y - margin;
    let near_fountain = p.x > world.fountain_min.x - margin
        && p.x < world.fountain_max.x + margin
        && p.y > world.fountain_min.y - margin
        && p.y < world.fountain_max.y + margin;
    inside && !near_fountain
}

/// A smooth hand-held walk through the square from a random start: walking pace
/// (0.3–0.5 m per frame), a turn rate that drifts either way (so both turning directions and
/// straight stretches occur), steering away from walls and the fountain, the camera turned
/// off the walking direction by a per-walk angle plus a slow pan, small pitch and roll
/// jitter, and a little vertical bob. Many short walks give the training set the variety of
/// headings, turns and viewpoints a model needs to generalise to held-out walks.
// The oscillation phases are drawn from [0, 6.28) rather than [0, τ): the built-in scene (and
// the results recorded for it) depend on these exact draws.
#[allow(clippy::approx_constant)]
pub fn trajectory(world: &World, rng: &mut Rng, frames: usize) -> Vec<CameraPose> {
    let centre = world.steer_to;
    let mut p = loop {
        let p = DVec3::new(rng.range(4.0, SQUARE_X - 4.0), rng.range(4.0, SQUARE_Y - 4.0), 0.0);
        if walkable(world, p, 4.0) {
            break p;
        }
    };
    let mut heading = rng.range(0.0, std::f64::consts::TAU);
    let speed = rng.range(0.3, 0.5);
    let (turn_bias, turn_amp, turn_freq, turn_phase) =
        (rng.range(-0.05, 0.05), rng.range(0.0, 0.04), rng.range(0.05, 0.2), rng.range(0.0, 6.28));
    let (pan_amp, pan_freq, pan_phase) = (rng.range(0.05, 0.3), rng.range(0.05, 0.12), rng.range(0.0, 6.28));
    let look_out = rng.range(-0.6, 0.6);
    let mut poses = Vec::with_capacity(frames);
    for i in 0..frames {
        let yaw = heading + look_out + pan_amp * (pan_freq * i as f64 + pan_phase).sin();
        let pitch = 0.05 + 0.03 * (0.31 * i as f64).sin() + 0.01 * rng.normal();
        let roll = 0.02 * (0.23 * i as f64).sin() + 0.008 * rng.normal();
        let bob = 0.03 * (1.7 * i as f64).sin();
        poses.push(CameraPose::new(DVec3::new(p.x, p.y, 1.6 + bob), camera_rotation(yaw, pitch, roll)));
        // Next step: drift the heading, and steer towards the centre when the step ahead
        // gets close to a wall or the fountain.
        heading += turn_bias + turn_amp * (turn_freq * i as f64 + turn_phase).sin();
        let ahead = |h: f64| p + DVec3::new(h.cos(), h.sin(), 0.0) * (speed * 6.0);
        let mut turns = 0;
        while !walkable(world, ahead(heading), 3.0) && turns < 64 {
            let to_centre = (centre - p).y.atan2((centre - p).x);
            let off =
                (to_centre - heading + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            heading += off.signum() * 0.1;
            turns += 1;
        }
        p += DVec3::new(heading.cos(), heading.sin(), 0.0) * speed;
    }
    poses
}

/// Renders and writes a scene: `seqN/frameXXXXX.png`, `dataset_train.txt`,
/// `dataset_test.txt`. Sequences 1..=train are the training split, the rest the test split.
/// Standing at a random walkable spot, turning at a steady random rate (0.6–2.4° a frame,
/// either way) with a slow pitch sway and a little hand shake.
pub fn turning(world: &World, rng: &mut Rng, frames: usize) -> Vec<CameraPose> {
    let p = loop {
        let p = DVec3::new(rng.range(4.0, SQUARE_X - 4.0), rng.range(4.0, SQUARE_Y - 4.0), 0.0);
        if walkable(world, p, 3.0) {
            break p;
        }
    };
    let start = rng.range(0.0, std::f64::consts::TAU);
    let rate = rng.range(0.6, 2.4).to_radians() * if rng.range(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
    let (pitch0, sway) = (rng.range(-0.02, 0.12), rng.range(0.0, 0.05));
    (0..frames)
        .map(|i| {
            let yaw = start + rate * i as f64;
            let pitch = pitch0 + sway * (0.2 * i as f64).sin() + 0.005 * rng.normal();
            let roll = 0.01 * (0.23 * i as f64).sin() + 0.005 * rng.normal();
            CameraPose::new(DVec3::new(p.x, p.y, 1.6), camera_rotation(yaw, pitch, roll))
        })
        .collect()
}

pub fn write_scene(out: &Path, config: &SynthConfig) -> Result<(Vec<Frame>, Vec<Frame>)> {
    let mut rng = Rng::new(config.seed);
    let world = World::generated(config.world);
    let (mut train, mut test) = (Vec::new(), Vec::new());
    let total = config.train_sequences + config.test_sequences;
    for seq in 1..=total {
        let dir = out.join(format!("seq{seq}"));
        std::fs::create_dir_all(&dir).map_err(|source| Error::Io { path: dir.clone(), source })?;
        let poses = match config.motion {
            Motion::Walk => trajectory(&world, &mut rng, config.frames_per_sequence),
            Motion::Turn => turning(&world, &mut rng, config.frames_per_sequence),
        };
        for (i, pose) in poses.iter().enumerate() {
            let name = format!("seq{seq}/frame{:05}.png", i + 1);
            let path = out.join(&name);
            let pixels = world.render(pose, config.width, config.height, config.supersample);
            let img = image::RgbImage::from_raw(config.width as u32, config.height as u32, pixels)
                .expect("buffer size matches");
            let mut bytes = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
                .map_err(|e| Error::Format { path: path.clone(), message: format!("encoding PNG: {e}") })?;
            crate::fs::write_atomically(&path, &bytes)?;
            let frame = Frame { name, sequence: format!("seq{seq}"), pose: *pose };
            if seq <= config.train_sequences {
                train.push(frame);
            } else {
                test.push(frame);
            }
        }
    }
    write_labels(&out.join("dataset_train.txt"), &train)?;
    write_labels(&out.join("dataset_test.txt"), &test)?;
    let readme = format!(
        "Synthetic town square {} rendered by `relmobnet synth` (seed {}, {}×{}, FOV {CAMBRIDGE_FOV_DEG}°, {:?}).\n\
         Cambridge Landmarks format: camera centre X Y Z (metres, z up) and the world-to-camera quaternion W P Q R.\n\
         Training sequences: seq1..seq{}; test sequences: seq{}..seq{}.\n",
        config.world,
        config.seed,
        config.width,
        config.height,
        config.motion,
        config.train_sequences,
        config.train_sequences + 1,
        total
    );
    crate::fs::write_atomically(&out.join("README.txt"), readme.as_bytes())?;
    Ok((train, test))
}
