//! The odometry figures: every walk seen from above (along gravity) with the ground truth and
//! each estimator's track, and the rotation error of each step along the walks.

use std::path::Path;

use glam::DVec3;
use plotters::prelude::*;

use super::{finish, plot_err, register_font, tmp_path, COLORS};
use crate::error::Result;
use crate::odometry::{metrics, world_poses, Walk};

/// The world's up direction as the walks' cameras see it: the mean of their image-up axes
/// (camera −y, x right, y down) in world coordinates.
fn up(walks: &[Walk]) -> DVec3 {
    let sum: DVec3 = walks.iter().flat_map(|w| &w.truth).map(|p| p.axis_in_world(DVec3::NEG_Y)).sum();
    sum.try_normalize().unwrap_or(DVec3::Z)
}

/// Two axes of the plane across `up`: the world axis least along `up`, made perpendicular,
/// and `up` × it.
fn plane_axes(up: DVec3) -> (DVec3, DVec3) {
    let pick = [DVec3::X, DVec3::Y, DVec3::Z].into_iter().min_by(|a, b| a.dot(up).abs().total_cmp(&b.dot(up).abs()));
    let a = pick.expect("three axes");
    let a = (a - up * a.dot(up)).normalize();
    (a, up.cross(a))
}

/// Every walk from above: truth in black, estimators in colour, the start (shared) as a
/// circle and each track's end as a cross; equal scales on both axes.
pub fn top_down(path: &Path, walks: &[Walk], units: &str) -> Result<()> {
    register_font();
    let (a, b) = plane_axes(up(walks));
    let flat = |c: DVec3| (c.dot(a), c.dot(b));
    let all: Vec<(f64, f64)> = walks
        .iter()
        .flat_map(|w| w.truth.iter().chain(w.tracks.iter().flat_map(|t| &t.poses)))
        .map(|p| flat(p.centre))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let (x0, x1) = all.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p.0), hi.max(p.0)));
    let (y0, y1) = all.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    let half = 0.55 * (x1 - x0).max(y1 - y0).max(1e-6);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let tmp = tmp_path(path);
    {
        let root = BitMapBackend::new(&tmp, (900, 900)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption("Trajectories seen from above (along gravity)", ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d((cx - half)..(cx + half), (cy - half)..(cy + half))
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc(format!("across gravity, axis 1 ({units})"))
            .y_desc(format!("across gravity, axis 2 ({units})"))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        let mut names = vec!["ground truth".to_string()];
        for w in walks {
            for t in &w.tracks {
                if !names.contains(&t.estimator) {
                    names.push(t.estimator.clone());
                }
            }
        }
        for (k, name) in names.iter().enumerate() {
            let color = if k == 0 { BLACK } else { COLORS[(k - 1) % COLORS.len()] };
            let mut labelled = false;
            for w in walks {
                let poses = if k == 0 {
                    Some(&w.truth)
                } else {
                    w.tracks.iter().find(|t| &t.estimator == name).map(|t| &t.poses)
                };
                let Some(poses) = poses else { continue };
                let line: Vec<(f64, f64)> = poses.iter().map(|p| flat(p.centre)).collect();
                let s = chart
                    .draw_series(LineSeries::new(line.clone(), color.stroke_width(if k == 0 { 3 } else { 2 })))
                    .map_err(|e| plot_err(path, e))?;
                if !labelled {
                    s.label(name.as_str())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3)));
                    labelled = true;
                }
                if let (Some(&start), Some(&end)) = (line.first(), line.last()) {
                    if k == 0 {
                        chart
                            .draw_series(std::iter::once(Circle::new(start, 6, BLACK.stroke_width(2))))
                            .map_err(|e| plot_err(path, e))?;
                    }
                    chart
                        .draw_series(std::iter::once(Cross::new(end, 6, color.stroke_width(2))))
                        .map_err(|e| plot_err(path, e))?;
                }
            }
        }
        legend_and_present(chart, &root, path)?;
    }
    finish(&tmp, path)
}

/// The rotation error of each step along the walks: every walk's steps as dots, the median
/// over the walks at each step as a line, one colour per estimator.
pub fn rotation_along_walk(path: &Path, walks: &[Walk]) -> Result<()> {
    register_font();
    let mut series: Vec<(String, Vec<Vec<f64>>)> = Vec::new();
    for w in walks {
        let truth = world_poses(&w.truth);
        for t in &w.tracks {
            let (_, r) = metrics::rpe(&world_poses(&t.poses), &truth)?;
            match series.iter_mut().find(|s| s.0 == t.estimator) {
                Some(s) => s.1.push(r),
                None => series.push((t.estimator.clone(), vec![r])),
            }
        }
    }
    let steps = series.iter().flat_map(|s| s.1.iter().map(Vec::len)).max().unwrap_or(1).max(1);
    let ymax =
        series.iter().flat_map(|s| s.1.iter().flatten()).copied().filter(|v| v.is_finite()).fold(1.0, f64::max) * 1.1;
    let tmp = tmp_path(path);
    {
        let root = BitMapBackend::new(&tmp, (900, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption("Rotation error of each step along the walks (RPE)", ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(0.5..(steps as f64 + 0.5), 0.0..ymax)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("step along the walk")
            .y_desc("rotation error (°)")
            .x_labels(steps.min(20))
            .x_label_formatter(&|x| format!("{x:.0}"))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        for (k, (name, per_walk)) in series.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            let offset = 0.12 * (k as f64 - 0.5 * (series.len() as f64 - 1.0));
            let dots = per_walk.iter().flat_map(|r| r.iter().enumerate().map(|(i, v)| (i as f64 + 1.0 + offset, *v)));
            chart
                .draw_series(dots.map(|p| Circle::new(p, 3, color.mix(0.45).filled())))
                .map_err(|e| plot_err(path, e))?;
            let medians: Vec<(f64, f64)> = (0..steps)
                .filter_map(|i| {
                    let at: Vec<f64> = per_walk.iter().filter_map(|r| r.get(i).copied()).collect();
                    (!at.is_empty()).then(|| (i as f64 + 1.0, metrics::Spread::of(&at).median))
                })
                .collect();
            chart
                .draw_series(LineSeries::new(medians, color.stroke_width(3)))
                .map_err(|e| plot_err(path, e))?
                .label(format!("{name} (median over walks)"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3)));
        }
        legend_and_present(chart, &root, path)?;
    }
    finish(&tmp, path)
}

/// Draws the series' legend and writes the figure's pixels.
fn legend_and_present<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    mut chart: ChartContext<'a, DB, CT>,
    root: &DrawingArea<DB, plotters::coord::Shift>,
    path: &Path,
) -> Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))
}
