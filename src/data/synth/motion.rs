//! How the camera moves through a square: Cambridge-like walks, the first wandering walks,
//! and turning on the spot.

use glam::DVec3;

use super::world::{camera_rotation, World, SQUARE_X, SQUARE_Y};
use crate::pose::CameraPose;
use crate::rng::Rng;

/// How the camera moves along a sequence.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Motion {
    /// Hand-held walks that turn as Cambridge Landmarks' do (the default data; docs/DATA.md
    /// compares their pair statistics with RPNet's real pairs).
    #[default]
    Walk,
    /// The first built-in walks: drifting headings and sharp turns at the walls, so pairs
    /// turn far more than Cambridge's (p90 over 100°). Kept so earlier measurements reproduce.
    Wander,
    /// Standing at one spot and turning: every pair's relative pose is a pure rotation that
    /// the image content alone fixes (a pretraining task for rotation).
    Turn,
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

/// Candidate walks [`walk`] draws at most (then it takes the last one). Candidates that turn
/// fast circle within about 15 m, so clear ones exist in any square for walks of any length.
const WALK_TRIES: usize = 10_000;

/// A hand-held walk with Cambridge Landmarks' turn statistics: walking pace (0.45–0.75 m a
/// frame), a steady turn of up to ±3.6° a frame with a slow wobble, the camera turned off
/// the walking direction by a per-walk angle plus a pan, pitch and roll jitter and a little
/// bob. No steering at walls, which is what made [`wander`] turn sharply: a walk is drawn
/// again until its whole path keeps 2.5 m from the façades and the fountain.
pub fn walk(world: &World, rng: &mut Rng, frames: usize) -> Vec<CameraPose> {
    let mut path = Vec::new();
    for _ in 0..WALK_TRIES {
        path = walk_path(rng, frames);
        if path.iter().all(|(p, _)| walkable(world, *p, 2.5)) {
            break;
        }
    }
    let look_out = rng.range(-0.6, 0.6);
    let (pan_amp, pan_freq, pan_phase) =
        (rng.range(0.05, 0.25), rng.range(0.05, 0.12), rng.range(0.0, std::f64::consts::TAU));
    path.iter()
        .enumerate()
        .map(|(i, &(p, heading))| {
            let i = i as f64;
            let yaw = heading + look_out + pan_amp * (pan_freq * i + pan_phase).sin();
            let pitch = 0.05 + 0.03 * (0.31 * i).sin() + 0.01 * rng.normal();
            let roll = 0.02 * (0.23 * i).sin() + 0.008 * rng.normal();
            let bob = 0.03 * (1.7 * i).sin();
            CameraPose::new(DVec3::new(p.x, p.y, 1.6 + bob), camera_rotation(yaw, pitch, roll))
        })
        .collect()
}

/// A candidate walk's ground positions and walking headings.
fn walk_path(rng: &mut Rng, frames: usize) -> Vec<(DVec3, f64)> {
    let mut p = DVec3::new(rng.range(2.5, SQUARE_X - 2.5), rng.range(2.5, SQUARE_Y - 2.5), 0.0);
    let mut heading = rng.range(0.0, std::f64::consts::TAU);
    let speed = rng.range(0.45, 0.75);
    let rate = rng.range(-3.6, 3.6).to_radians();
    let (wobble, wobble_freq, wobble_phase) =
        (rng.range(0.0, 0.6).to_radians(), rng.range(0.05, 0.15), rng.range(0.0, std::f64::consts::TAU));
    (0..frames)
        .map(|i| {
            let here = (p, heading);
            heading += rate + wobble * (wobble_freq * i as f64 + wobble_phase).sin();
            p += DVec3::new(heading.cos(), heading.sin(), 0.0) * speed;
            here
        })
        .collect()
}

/// The first built-in walks ([`Motion::Wander`]), from a random start: walking pace
/// (0.3–0.5 m per frame), a turn rate that drifts either way (so both turning directions and
/// straight stretches occur), steering away from walls and the fountain, the camera turned
/// off the walking direction by a per-walk angle plus a slow pan, small pitch and roll
/// jitter, and a little vertical bob. Many short walks give the training set the variety of
/// headings, turns and viewpoints a model needs to generalise to held-out walks.
// The oscillation phases are drawn from [0, 6.28) rather than [0, τ): the scenes rendered with
// these walks (and the results recorded for them) depend on these exact draws.
#[allow(clippy::approx_constant)]
pub fn wander(world: &World, rng: &mut Rng, frames: usize) -> Vec<CameraPose> {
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
