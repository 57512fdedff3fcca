//! The built-in square's world: façades, fountain, ground and sky, their colours and
//! sunlight, and the CPU ray caster that renders a pinhole view of it.

use glam::{DMat3, DQuat, DVec3};
use rayon::prelude::*;

use crate::pose::{intrinsics, CameraPose, CAMBRIDGE_FOV_DEG};

pub const SQUARE_X: f64 = 35.0;
pub const SQUARE_Y: f64 = 25.0;

/// A façade: a vertical rectangle on one side of the square, facing inwards.
#[derive(Clone, Copy, Debug)]
pub struct Facade {
    /// 0: the plane y = coord, spanning x; 1: the plane x = coord, spanning y.
    pub axis: u8,
    pub coord: f64,
    pub from: f64,
    pub to: f64,
    pub height: f64,
    pub style: FacadeStyle,
}

#[derive(Clone, Copy, Debug)]
pub struct FacadeStyle {
    pub wall: [f32; 3],
    pub bricks: bool,
    pub window_period: f64,
    pub floor_height: f64,
    pub sign: [f32; 3],
}

const fn style(wall: [f32; 3], bricks: bool, window_period: f64, floor_height: f64, sign: [f32; 3]) -> FacadeStyle {
    FacadeStyle { wall, bricks, window_period, floor_height, sign }
}

/// The buildings around the square.
pub const FACADES: [Facade; 8] = [
    Facade {
        axis: 0,
        coord: SQUARE_Y,
        from: 0.0,
        to: 14.0,
        height: 13.0,
        style: style([0.62, 0.30, 0.22], true, 2.4, 3.2, [0.85, 0.1, 0.1]),
    },
    Facade {
        axis: 0,
        coord: SQUARE_Y,
        from: 14.0,
        to: 24.0,
        height: 9.0,
        style: style([0.85, 0.80, 0.62], false, 2.0, 3.0, [0.1, 0.3, 0.8]),
    },
    Facade {
        axis: 0,
        coord: SQUARE_Y,
        from: 24.0,
        to: SQUARE_X,
        height: 16.0,
        style: style([0.55, 0.57, 0.60], false, 1.6, 3.4, [0.95, 0.75, 0.1]),
    },
    Facade {
        axis: 1,
        coord: SQUARE_X,
        from: 0.0,
        to: 12.0,
        height: 11.0,
        style: style([0.72, 0.45, 0.30], true, 3.0, 3.5, [0.1, 0.6, 0.2]),
    },
    Facade {
        axis: 1,
        coord: SQUARE_X,
        from: 12.0,
        to: SQUARE_Y,
        height: 14.0,
        style: style([0.90, 0.88, 0.84], false, 2.2, 3.1, [0.7, 0.1, 0.6]),
    },
    Facade {
        axis: 0,
        coord: 0.0,
        from: 0.0,
        to: 18.0,
        height: 10.0,
        style: style([0.40, 0.45, 0.55], true, 2.6, 3.0, [0.9, 0.45, 0.1]),
    },
    Facade {
        axis: 0,
        coord: 0.0,
        from: 18.0,
        to: SQUARE_X,
        height: 12.0,
        style: style([0.78, 0.66, 0.50], false, 1.9, 3.3, [0.2, 0.7, 0.75]),
    },
    Facade {
        axis: 1,
        coord: 0.0,
        from: 0.0,
        to: SQUARE_Y,
        height: 15.0,
        style: style([0.58, 0.36, 0.28], true, 2.8, 3.6, [0.95, 0.95, 0.2]),
    },
];

/// The fountain: an axis-aligned box in the middle of the square.
pub const FOUNTAIN_MIN: DVec3 = DVec3::new(15.5, 10.5, 0.0);
pub const FOUNTAIN_MAX: DVec3 = DVec3::new(19.5, 14.5, 1.1);

/// One town square: its buildings, fountain, paving and sun. [`World::square`] is the
/// built-in scene; [`World::generated`] makes other squares of the same size for
/// pretraining (other façades, colours, window rhythms, fountain and sun).
#[derive(Clone, Debug)]
pub struct World {
    pub facades: [Facade; 8],
    pub fountain_min: DVec3,
    pub fountain_max: DVec3,
    /// Unit direction towards the sun.
    pub sun: DVec3,
    /// Paving: the usual stones and the diagonal band's.
    pub paving: [[f32; 3]; 2],
    /// Seed of the per-square texture noise (0 for the built-in square).
    pub texture_seed: u64,
    /// Where a walk steers when the way ahead is blocked.
    pub steer_to: DVec3,
    /// Light, sky and finish ([`super::Style`] changes them).
    pub look: super::Look,
}

impl World {
    /// The built-in square (the default data and the main job's scene).
    pub fn square() -> World {
        World {
            facades: FACADES,
            fountain_min: FOUNTAIN_MIN,
            fountain_max: FOUNTAIN_MAX,
            sun: sun_direction(),
            paving: [[0.66, 0.62, 0.55], [0.42, 0.36, 0.33]],
            texture_seed: 0,
            // The centre, as the built-in square's walks always have (its fountain is there,
            // and the walks turn before they reach it).
            steer_to: DVec3::new(SQUARE_X / 2.0, SQUARE_Y / 2.0, 0.0),
            look: super::Look::default(),
        }
    }

    /// World `id`: 0 is [`World::square`]; any other id a generated square, deterministic
    /// for its id. The outline (35 × 25 m, façades on all four sides) stays; where the
    /// façades meet, their heights, colours, materials, window rhythms and signs, the
    /// fountain's place and the sun's direction change.
    pub fn generated(id: u64) -> World {
        if id == 0 {
            return World::square();
        }
        let mut rng = crate::rng::Rng::new(0x5EED_0000 ^ id.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut facades = FACADES;
        // New break points along each side, keeping the sides' order.
        let cut = |rng: &mut crate::rng::Rng, len: f64| rng.range(0.3 * len, 0.7 * len);
        let (north, east, south) = (cut(&mut rng, SQUARE_X), cut(&mut rng, SQUARE_Y), cut(&mut rng, SQUARE_X));
        let north2 = rng.range(north + 4.0, SQUARE_X - 3.0);
        let sides = [
            (0.0, north),
            (north, north2),
            (north2, SQUARE_X),
            (0.0, east),
            (east, SQUARE_Y),
            (0.0, south),
            (south, SQUARE_X),
            (0.0, SQUARE_Y),
        ];
        let mut walls: Vec<[f32; 3]> = FACADES.iter().map(|f| f.style.wall).collect();
        let mut signs: Vec<[f32; 3]> = FACADES.iter().map(|f| f.style.sign).collect();
        rng.shuffle(&mut walls);
        rng.shuffle(&mut signs);
        for (i, f) in facades.iter_mut().enumerate() {
            (f.from, f.to) = sides[i];
            f.height = rng.range(8.0, 17.0);
            f.style.wall = jitter(&mut rng, walls[i], 0.12);
            f.style.sign = jitter(&mut rng, signs[i], 0.12);
            f.style.bricks = rng.range(0.0, 1.0) < 0.5;
            f.style.window_period = rng.range(1.5, 3.2);
            f.style.floor_height = rng.range(2.9, 3.7);
        }
        // At least 8 m of paving between the fountain and every wall, so walks can pass it.
        let centre = DVec3::new(rng.range(10.0, 25.0), rng.range(10.0, 15.0), 0.0);
        let half = DVec3::new(rng.range(1.2, 2.0), rng.range(1.2, 2.0), 0.0);
        let (az, el) = (rng.range(0.0, 360.0).to_radians(), rng.range(20.0, 55.0).to_radians());
        World {
            facades,
            fountain_min: centre - half,
            fountain_max: centre + half + DVec3::new(0.0, 0.0, rng.range(0.7, 1.5)),
            sun: DVec3::new(az.cos() * el.cos(), az.sin() * el.cos(), el.sin()),
            paving: [jitter(&mut rng, [0.66, 0.62, 0.55], 0.1), jitter(&mut rng, [0.42, 0.36, 0.33], 0.1)],
            texture_seed: id,
            steer_to: farthest_quarter_from(centre),
            look: super::Look::default(),
        }
    }
}

/// A colour moved by up to ±`amount` per channel, kept within [0.05, 0.95].
fn jitter(rng: &mut crate::rng::Rng, c: [f32; 3], amount: f64) -> [f32; 3] {
    c.map(|v| (v + rng.range(-amount, amount) as f32).clamp(0.05, 0.95))
}

/// The middle of the square's quarter farthest from `p` (where walks get round a fountain).
fn farthest_quarter_from(p: DVec3) -> DVec3 {
    let quarters = [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)]
        .map(|(fx, fy)| DVec3::new(fx * SQUARE_X, fy * SQUARE_Y, 0.0));
    let distance = |q: &DVec3| (q.x - p.x).hypot(q.y - p.y);
    quarters.into_iter().max_by(|a, b| distance(a).total_cmp(&distance(b))).unwrap_or(quarters[0])
}

fn hash(a: i64, b: i64, seed: u64) -> f32 {
    let mut z = (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ seed;
    z = (z ^ (z >> 31)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z ^= z >> 29;
    (z >> 40) as f32 / (1u64 << 24) as f32
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn shade(c: [f32; 3], k: f32) -> [f32; 3] {
    [c[0] * k, c[1] * k, c[2] * k]
}

fn tinted(c: [f32; 3], tint: [f32; 3]) -> [f32; 3] {
    [c[0] * tint[0], c[1] * tint[1], c[2] * tint[2]]
}

/// A known point of the built-in square: the middle of façade `index`'s sign (below its
/// light stripe), with the sign's colour as lit by the sun. Tests project it into frames.
pub fn sign_point(index: usize) -> (DVec3, [f32; 3]) {
    World::square().sign_point(index)
}

/// Casts a ray in the built-in square (see [`World::trace`]).
pub fn trace(o: DVec3, d: DVec3) -> (Surface, DVec3, [f32; 3]) {
    World::square().trace(o, d)
}

/// Renders one frame of the built-in square (see [`World::render`]).
pub fn render(pose: &CameraPose, width: usize, height: usize, supersample: usize) -> Vec<u8> {
    World::square().render(pose, width, height, supersample)
}

impl World {
    /// Texture noise in [0, 1): the built-in square's for texture seed 0, another per square.
    fn noise(&self, a: i64, b: i64, seed: u64) -> f32 {
        hash(a, b, seed ^ self.texture_seed.wrapping_mul(0x0000_0100_0000_01B3))
    }

    /// Distance of façade `index`'s door (and sign) from the façade's start.
    fn door_centre(&self, f: &Facade, index: usize) -> f64 {
        (f.to - f.from) * (0.3 + 0.4 * self.noise(index as i64, 7, 1) as f64)
    }

    /// The middle of façade `index`'s sign and its lit colour.
    pub fn sign_point(&self, index: usize) -> (DVec3, [f32; 3]) {
        let f = &self.facades[index];
        let along = f.from + self.door_centre(f, index);
        let p = if f.axis == 0 { DVec3::new(along, f.coord, 2.58) } else { DVec3::new(f.coord, along, 2.58) };
        (p, shade(f.style.sign, self.light(facade_normal(f), false)))
    }

    /// Colour of a façade at (u along the façade from its start, v height above ground).
    pub fn facade_color(&self, f: &Facade, index: usize, u: f64, v: f64) -> [f32; 3] {
        let s = &f.style;
        // Ground floor: a door in the middle third, a sign band above it.
        let door_centre = self.door_centre(f, index);
        if v < s.floor_height {
            if (u - door_centre).abs() < 0.8 && v < 2.3 {
                return if (u - door_centre).abs() > 0.7 || v > 2.2 { [0.15, 0.1, 0.05] } else { [0.35, 0.2, 0.1] };
            }
            if (u - door_centre).abs() < 2.5 && v > 2.45 && v < 3.0 {
                // Sign: solid colour with a light stripe.
                return if (v - 2.72).abs() < 0.05 { [0.95, 0.95, 0.95] } else { s.sign };
            }
        }
        // Windows on the upper floors (and beside the door on the ground floor).
        let floor = (v / s.floor_height).floor();
        let fv = v - floor * s.floor_height;
        let wu = u.rem_euclid(s.window_period);
        let in_window =
            wu > 0.35 * s.window_period && wu < 0.75 * s.window_period && fv > 0.9 && fv < s.floor_height - 0.6;
        let near_door = v < s.floor_height && (u - door_centre).abs() < 2.6;
        if in_window && !near_door && v < f.height - 0.5 {
            let frame =
                wu < 0.38 * s.window_period || wu > 0.72 * s.window_period || fv < 0.97 || fv > s.floor_height - 0.67;
            if frame {
                return [0.92, 0.92, 0.9];
            }
            let pane = self.noise(index as i64 * 1000 + (u / s.window_period).floor() as i64, floor as i64, 3);
            return mix([0.12, 0.2, 0.32], [0.45, 0.6, 0.75], pane * 0.6 + (fv / s.floor_height) as f32 * 0.4);
        }
        // Cornice at the top.
        if v > f.height - 0.4 {
            return shade(s.wall, 0.7);
        }
        if s.bricks {
            let row = (v / 0.3).floor();
            let offset = if row as i64 % 2 == 0 { 0.0 } else { 0.3 };
            let bu = (u + offset) / 0.6;
            let mortar = (v.rem_euclid(0.3)) < 0.04 || ((u + offset).rem_euclid(0.6)) < 0.04;
            if mortar {
                return [0.75, 0.73, 0.68];
            }
            return shade(s.wall, 0.85 + 0.3 * self.noise(bu.floor() as i64, row as i64, index as u64));
        }
        // Render: plaster with faint large-scale variation and floor lines.
        let band = if fv < 0.12 { 0.8 } else { 1.0 };
        shade(s.wall, band * (0.92 + 0.16 * self.noise((u / 1.7).floor() as i64, floor as i64, 11 + index as u64)))
    }

    fn ground_color(&self, p: DVec3) -> [f32; 3] {
        let (tx, ty) = (p.x.floor() as i64, p.y.floor() as i64);
        let grout = p.x.rem_euclid(1.0) < 0.04 || p.y.rem_euclid(1.0) < 0.04;
        if grout {
            return [0.3, 0.3, 0.28];
        }
        // A diagonal band of darker stones across the square.
        let band = ((p.x - p.y * 1.4).rem_euclid(12.0)) < 1.5;
        let base = if band { self.paving[1] } else { self.paving[0] };
        shade(base, 0.85 + 0.3 * self.noise(tx, ty, 5))
    }

    fn fountain_color(&self, p: DVec3, normal: DVec3) -> [f32; 3] {
        if normal.z > 0.5 {
            // Water with ripples.
            let r = ((p.x * 3.0).sin() * (p.y * 2.0).cos()) as f32;
            return [0.2 + 0.05 * r, 0.4 + 0.05 * r, 0.6 + 0.08 * r];
        }
        let stripe = (p.z * 6.0).floor() as i64 % 2 == 0;
        if stripe {
            [0.85, 0.82, 0.75]
        } else {
            [0.6, 0.55, 0.5]
        }
    }
}

/// Direction towards the sun in the built-in square (azimuth 40° from +x, elevation 35°): façades are lit by their
/// orientation, the ground and the fountain take the façades' shadows, and the sky glows
/// towards the sun, as outdoors, so the heading shows in an image's overall light.
pub fn sun_direction() -> DVec3 {
    let (az, el) = (40f64.to_radians(), 35f64.to_radians());
    DVec3::new(az.cos() * el.cos(), az.sin() * el.cos(), el.sin())
}

/// The inward-facing normal of a façade.
pub fn facade_normal(f: &Facade) -> DVec3 {
    let towards_centre = if f.axis == 0 { SQUARE_Y / 2.0 - f.coord } else { SQUARE_X / 2.0 - f.coord };
    let n = towards_centre.signum();
    if f.axis == 0 {
        DVec3::new(0.0, n, 0.0)
    } else {
        DVec3::new(n, 0.0, 0.0)
    }
}

/// What a ray hits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Surface {
    Sky,
    Ground,
    Fountain,
    Facade(usize),
}

/// World-to-camera rotation for a heading (yaw, radians from +x), pitch (up positive) and
/// roll; camera axes x right, y down, z forward.
pub fn camera_rotation(yaw: f64, pitch: f64, roll: f64) -> DQuat {
    let forward = DVec3::new(yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), pitch.sin());
    let right0 = DVec3::new(yaw.sin(), -yaw.cos(), 0.0);
    let down0 = forward.cross(right0);
    let (right, down) = (right0 * roll.cos() + down0 * roll.sin(), down0 * roll.cos() - right0 * roll.sin());
    // Rows of R are the camera axes in world coordinates.
    DQuat::from_mat3(&DMat3::from_cols(right, down, forward).transpose()).normalize()
}

impl World {
    /// Light on a surface with outward normal `n`: ambient sky light plus direct sun.
    fn light(&self, n: DVec3, in_shadow: bool) -> f32 {
        let direct = if in_shadow { 0.0 } else { n.dot(self.sun).max(0.0) };
        (self.look.ambient + self.look.sun * direct) as f32
    }

    fn sky_color(&self, d: DVec3) -> [f32; 3] {
        let t = d.z.clamp(0.0, 1.0) as f32;
        let base = mix(self.look.sky[0], self.look.sky[1], t.sqrt());
        let glow = d.dot(self.sun).max(0.0).powi(6) as f32 * (self.look.sun.min(0.5) * 2.0) as f32;
        mix(base, tinted([1.0, 0.97, 0.88], self.look.tint), 0.7 * glow)
    }

    /// The nearest surface a ray (origin, unit direction) hits: distance, surface, outward normal.
    fn hit(&self, o: DVec3, d: DVec3) -> (f64, Surface, DVec3) {
        let mut best = (f64::INFINITY, Surface::Sky, DVec3::Z);
        for (i, f) in self.facades.iter().enumerate() {
            let (oc, dc) = if f.axis == 0 { (o.y, d.y) } else { (o.x, d.x) };
            if dc.abs() < 1e-12 {
                continue;
            }
            let t = (f.coord - oc) / dc;
            if t <= 1e-6 || t >= best.0 {
                continue;
            }
            let p = o + d * t;
            let along = if f.axis == 0 { p.x } else { p.y };
            if along >= f.from && along <= f.to && p.z >= 0.0 && p.z <= f.height {
                best = (t, Surface::Facade(i), facade_normal(f));
            }
        }
        if d.z < -1e-12 {
            let t = -o.z / d.z;
            if t > 1e-6 && t < best.0 {
                best = (t, Surface::Ground, DVec3::Z);
            }
        }
        // Slab test for the fountain box; the normal is that of the face the ray enters.
        let inv = DVec3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let (t0, t1) = ((self.fountain_min - o) * inv, (self.fountain_max - o) * inv);
        let near = t0.min(t1);
        let (tmin, tmax) = (near.max_element(), t0.max(t1).min_element());
        if tmin > 1e-6 && tmin <= tmax && tmin < best.0 {
            let axis = if near.x >= near.y && near.x >= near.z {
                DVec3::X * -d.x.signum()
            } else if near.y >= near.z {
                DVec3::Y * -d.y.signum()
            } else {
                DVec3::Z * -d.z.signum()
            };
            best = (tmin, Surface::Fountain, axis);
        }
        best
    }

    /// Casts a ray (origin, unit direction): the surface, the hit point and its colour.
    pub fn trace(&self, o: DVec3, d: DVec3) -> (Surface, DVec3, [f32; 3]) {
        let (t, surface, normal) = self.hit(o, d);
        if surface == Surface::Sky {
            return (surface, o + d * 1e3, self.sky_color(d));
        }
        let p = o + d * t;
        // The ground and the fountain take shadows (a ray towards the sun that hits something);
        // façades are lit by their orientation alone.
        let shadowed_light = || self.light(normal, self.hit(p + normal * 1e-4, self.sun).1 != Surface::Sky);
        let (color, lit) = match surface {
            Surface::Ground => (self.ground_color(p), shadowed_light()),
            Surface::Fountain => (self.fountain_color(p, normal), shadowed_light()),
            Surface::Facade(i) => {
                let f = &self.facades[i];
                let along = if f.axis == 0 { p.x } else { p.y };
                (self.facade_color(f, i, along - f.from, p.z), self.light(normal, false))
            }
            Surface::Sky => unreachable!(),
        };
        // Distance haze, so far surfaces lose a little contrast as in real footage.
        let haze = (1.0 - (-t / 120.0).exp()) as f32;
        (surface, p, mix(tinted(shade(color, lit), self.look.tint), self.look.haze, haze))
    }

    /// Renders one frame: interleaved RGB8.
    pub fn render(&self, pose: &CameraPose, width: usize, height: usize, supersample: usize) -> Vec<u8> {
        let k = intrinsics(width as f64, height as f64, CAMBRIDGE_FOV_DEG);
        let (f, cx, cy) = (k.x_axis.x, k.z_axis.x, k.z_axis.y);
        let cam_to_world = pose.rotation.conjugate();
        let s = supersample.max(1);
        let rows: Vec<Vec<u8>> = (0..height)
            .into_par_iter()
            .map(|y| {
                let mut row = Vec::with_capacity(width * 3);
                for x in 0..width {
                    let mut acc = [0f32; 3];
                    for sy in 0..s {
                        for sx in 0..s {
                            let px = x as f64 + (sx as f64 + 0.5) / s as f64;
                            let py = y as f64 + (sy as f64 + 0.5) / s as f64;
                            let d = cam_to_world * DVec3::new((px - cx) / f, (py - cy) / f, 1.0).normalize();
                            let c = self.trace(pose.centre, d).2;
                            for i in 0..3 {
                                acc[i] += c[i];
                            }
                        }
                    }
                    let mut c = acc.map(|v| v / (s * s) as f32);
                    if let Some(levels) = self.look.levels {
                        c = super::posterise(c, levels);
                    }
                    for v in c {
                        row.push((v * 255.0).round().clamp(0.0, 255.0) as u8);
                    }
                }
                row
            })
            .collect();
        rows.concat()
    }
}
