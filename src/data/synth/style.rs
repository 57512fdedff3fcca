//! Rendered styles of a square: the same geometry and camera poses under another look —
//! other façade palettes and materials, another light, a painted finish — for the texture
//! invariance test of the paper's Table 2 (which restyles its test sets with
//! fast-neural-style; these need no weights).

use super::World;

/// A square's look: light and the colours of its air and sky. [`Look::default`] is the
/// built-in one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Look {
    /// Sky light every surface gets.
    pub ambient: f64,
    /// Direct sunlight on a surface facing the sun.
    pub sun: f64,
    /// Colour of the light (multiplies every lit colour).
    pub tint: [f32; 3],
    /// Sky at the horizon and at the zenith.
    pub sky: [[f32; 3]; 2],
    /// Colour far surfaces fade into.
    pub haze: [f32; 3],
    /// Posterised colour levels per channel (a painted look); `None` keeps every level.
    pub levels: Option<u8>,
}

impl Default for Look {
    fn default() -> Self {
        Look {
            ambient: 0.62,
            sun: 0.5,
            tint: [1.0, 1.0, 1.0],
            sky: [[0.78, 0.85, 0.95], [0.35, 0.55, 0.85]],
            haze: [0.75, 0.8, 0.88],
            levels: None,
        }
    }
}

/// The styles `relmobnet synth --style` renders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Style {
    /// The square as it is.
    Original,
    /// A grey day: no direct sun and no shadows, flat bright sky light, grey sky and haze.
    Overcast,
    /// Evening: the sun low in the west-south-west (elevation 7°), warm light, long shadows,
    /// a dim amber sky.
    LowSun,
    /// Other paint and materials: every façade's wall and sign colours rotated in hue and
    /// lightness, brick and plaster swapped, paving in other stones.
    Repainted,
    /// A painted look: the original colours posterised to four levels per channel, so
    /// fine texture (brick noise, paving grain) turns into flat patches.
    Posterised,
}

impl Style {
    /// The styles other than the original, in report order.
    pub const CHANGED: [Style; 4] = [Style::Overcast, Style::LowSun, Style::Repainted, Style::Posterised];

    /// The style's name as the command line writes it.
    pub fn name(self) -> &'static str {
        match self {
            Style::Original => "original",
            Style::Overcast => "overcast",
            Style::LowSun => "low-sun",
            Style::Repainted => "repainted",
            Style::Posterised => "posterised",
        }
    }

    /// `world` with this style's look (positions and sizes untouched).
    pub fn apply(self, world: &World) -> World {
        let mut w = world.clone();
        match self {
            Style::Original => {}
            Style::Overcast => {
                w.look = Look {
                    ambient: 0.95,
                    sun: 0.0,
                    tint: [0.97, 0.98, 1.0],
                    sky: [[0.82, 0.83, 0.85], [0.66, 0.68, 0.72]],
                    haze: [0.8, 0.81, 0.83],
                    levels: None,
                };
            }
            Style::LowSun => {
                let (az, el) = (200f64.to_radians(), 7f64.to_radians());
                w.sun = glam::DVec3::new(az.cos() * el.cos(), az.sin() * el.cos(), el.sin());
                w.look = Look {
                    ambient: 0.42,
                    sun: 0.85,
                    tint: [1.0, 0.78, 0.55],
                    sky: [[0.95, 0.62, 0.38], [0.32, 0.3, 0.45]],
                    haze: [0.85, 0.6, 0.45],
                    levels: None,
                };
            }
            Style::Repainted => {
                for f in w.facades.iter_mut() {
                    f.style.wall = repaint(f.style.wall);
                    f.style.sign = repaint(f.style.sign);
                    f.style.bricks = !f.style.bricks;
                }
                w.paving = [[0.52, 0.55, 0.6], [0.7, 0.62, 0.45]];
            }
            Style::Posterised => w.look.levels = Some(4),
        }
        w
    }
}

/// A colour moved around the colour wheel (its channels rotated) and inverted in lightness
/// about the middle, so light walls turn dark and red ones blue.
fn repaint(c: [f32; 3]) -> [f32; 3] {
    let rotated = [c[2], c[0], c[1]];
    rotated.map(|v| (0.95 - v * 0.8).clamp(0.08, 0.92))
}

/// Quantises a colour in [0, 1] to `levels` levels per channel (level centres).
pub fn posterise(c: [f32; 3], levels: u8) -> [f32; 3] {
    let n = levels.max(2) as f32;
    c.map(|v| ((v.clamp(0.0, 1.0) * n).floor().min(n - 1.0) + 0.5) / n)
}
