//! PNG figures with plotters: cumulative error histograms (the paper's Fig. 5), box plots of
//! rotation errors per scene and model (Fig. 6) and training curves. Text uses the bundled
//! DejaVu Sans Mono, so no system fonts are needed. No wgpu here.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::prelude::*;

use crate::error::{Error, Result};
use crate::eval::ModelReport;

mod loss_curves;
pub use loss_curves::loss_curves;
pub mod trajectory;

const FONT: &[u8] = include_bytes!("../../assets/DejaVuSansMono.ttf");

pub(crate) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bundled font is valid; registering it cannot fail for it.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

pub(crate) fn plot_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Format { path: path.to_path_buf(), message: format!("drawing the figure: {e}") }
}

pub(crate) const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Moves a figure plotters wrote to `tmp` into place, durably ([`crate::fs::rename_into_place`]).
pub(crate) fn finish(tmp: &Path, path: &Path) -> Result<()> {
    crate::fs::rename_into_place(tmp, path)
}

pub(crate) fn tmp_path(path: &Path) -> PathBuf {
    // plotters picks the encoder from the extension, so keep ".png" last.
    path.with_file_name(format!(".tmp.{}", path.file_name().unwrap().to_string_lossy()))
}

/// Cumulative share of pairs with error ≤ x, one curve per (model, scene).
pub fn cumulative(path: &Path, title: &str, x_label: &str, series: &[(String, Vec<f64>)]) -> Result<()> {
    register_font();
    let tmp = tmp_path(path);
    {
        let root = BitMapBackend::new(&tmp, (800, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let mut all: Vec<f64> = series.iter().flat_map(|(_, v)| v.iter().copied()).filter(|v| v.is_finite()).collect();
        all.sort_by(|a, b| a.total_cmp(b));
        // Show up to the 95th percentile so the interesting part is not squeezed.
        let xmax = all.get(((all.len() as f64) * 0.95) as usize).copied().unwrap_or(1.0).max(1e-6) * 1.1;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..xmax, 0.0..1.0)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("share of pairs")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        for (i, (name, values)) in series.iter().enumerate() {
            let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
            v.sort_by(|a, b| a.total_cmp(b));
            let n = v.len().max(1) as f64;
            let mut pts = vec![(0.0, 0.0)];
            for (k, x) in v.iter().enumerate() {
                pts.push((x.min(xmax), k as f64 / n));
                pts.push((x.min(xmax), (k + 1) as f64 / n));
            }
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        root.present().map_err(|e| plot_err(path, e))?;
    }
    finish(&tmp, path)
}

/// Writes each caption (its left edge in pixels, its text) in black on a white strip of
/// the given size: the panel titles of composite figures.
pub fn caption_strip(width: u32, height: u32, captions: &[(u32, String)]) -> Result<image::RgbImage> {
    register_font();
    let mut buf = vec![255u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        let style = ("sans-serif", (height as f64 * 0.8).max(8.0)).into_font().color(&BLACK);
        for (x, text) in captions {
            root.draw_text(text, &style, (*x as i32 + 2, 1)).map_err(|e| plot_err(Path::new("caption"), e))?;
        }
        root.present().map_err(|e| plot_err(Path::new("caption"), e))?;
    }
    image::RgbImage::from_raw(width, height, buf)
        .ok_or_else(|| Error::InvalidArgument("caption strip: buffer size".into()))
}

/// Panels of one size side by side, 8 px apart, each under its caption.
pub fn side_by_side(panels: &[(String, image::RgbImage)]) -> Result<image::RgbImage> {
    let (w, h) = panels.first().map(|p| p.1.dimensions()).unwrap_or((0, 0));
    if let Some((name, _)) = panels.iter().find(|p| p.1.dimensions() != (w, h)) {
        return Err(Error::InvalidArgument(format!("panel {name:?} differs in size from the first ({w}×{h})")));
    }
    let (gap, strip) = (8, (h / 8).clamp(12, 24));
    let n = panels.len() as u32;
    let width = (n * w + n.saturating_sub(1) * gap).max(1);
    let captions: Vec<(u32, String)> =
        panels.iter().enumerate().map(|(i, p)| (i as u32 * (w + gap), p.0.clone())).collect();
    let mut out = image::RgbImage::from_pixel(width, h + strip, image::Rgb([255, 255, 255]));
    image::imageops::overlay(&mut out, &caption_strip(width, strip, &captions)?, 0, 0);
    for (i, (_, panel)) in panels.iter().enumerate() {
        image::imageops::overlay(&mut out, panel, (i as u32 * (w + gap)) as i64, strip as i64);
    }
    Ok(out)
}

/// Panels of one size in rows of `cols` ([`side_by_side`] each, 8 px apart), with `legend`
/// (when not empty) on a strip below them.
pub fn grid(panels: &[(String, image::RgbImage)], cols: usize, legend: &str) -> Result<image::RgbImage> {
    let rows: Vec<image::RgbImage> = panels.chunks(cols.max(1)).map(side_by_side).collect::<Result<_>>()?;
    let width = rows.iter().map(|r| r.width()).max().unwrap_or(1);
    let legend_h = if legend.is_empty() { 0 } else { 22 };
    let height = rows.iter().map(|r| r.height() + 8).sum::<u32>() + legend_h;
    let mut out = image::RgbImage::from_pixel(width, height, image::Rgb([255, 255, 255]));
    let mut y = 0;
    for r in &rows {
        image::imageops::overlay(&mut out, r, 0, y as i64);
        y += r.height() + 8;
    }
    if legend_h > 0 {
        image::imageops::overlay(&mut out, &caption_strip(width, 18, &[(0, legend.to_string())])?, 0, y as i64);
    }
    Ok(out)
}

/// Writes an image as PNG, atomically.
pub fn save_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| Error::Format { path: path.to_path_buf(), message: format!("encoding PNG: {e}") })?;
    crate::fs::write_atomically(path, &bytes)
}

/// Box plots (median, quartiles, whiskers at 1.5 IQR) of one value per group.
pub fn box_plot(path: &Path, title: &str, y_label: &str, groups: &[(String, Vec<f64>)]) -> Result<()> {
    register_font();
    let tmp = tmp_path(path);
    {
        let root = BitMapBackend::new(&tmp, (120 * groups.len().max(3) as u32 + 140, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let stats: Vec<[f64; 5]> = groups
            .iter()
            .map(|(_, v)| {
                let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
                v.sort_by(|a, b| a.total_cmp(b));
                let q = |p: f64| if v.is_empty() { 0.0 } else { v[((v.len() - 1) as f64 * p).round() as usize] };
                let (q1, q2, q3) = (q(0.25), q(0.5), q(0.75));
                let iqr = q3 - q1;
                let lo = v.iter().copied().find(|&x| x >= q1 - 1.5 * iqr).unwrap_or(q1);
                let hi = v.iter().rev().copied().find(|&x| x <= q3 + 1.5 * iqr).unwrap_or(q3);
                [lo, q1, q2, q3, hi]
            })
            .collect();
        let ymax = stats.iter().map(|s| s[4]).fold(1e-6, f64::max) * 1.15;
        let n = groups.len();
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(60)
            .y_label_area_size(50)
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), 0.0..ymax)
            .map_err(|e| plot_err(path, e))?;
        let names: Vec<String> = groups.iter().map(|(g, _)| g.clone()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| names.get(x.round() as usize).cloned().unwrap_or_default())
            .y_desc(y_label)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        for (i, s) in stats.iter().enumerate() {
            let x = i as f64;
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.3, s[1]), (x + 0.3, s[3])],
                    color.mix(0.35).filled(),
                )))
                .map_err(|e| plot_err(path, e))?;
            chart
                .draw_series(std::iter::once(Rectangle::new([(x - 0.3, s[1]), (x + 0.3, s[3])], color.stroke_width(2))))
                .map_err(|e| plot_err(path, e))?;
            for seg in [
                vec![(x - 0.3, s[2]), (x + 0.3, s[2])],
                vec![(x, s[0]), (x, s[1])],
                vec![(x, s[3]), (x, s[4])],
                vec![(x - 0.15, s[0]), (x + 0.15, s[0])],
                vec![(x - 0.15, s[4]), (x + 0.15, s[4])],
            ] {
                chart
                    .draw_series(std::iter::once(PathElement::new(seg, BLACK.stroke_width(2))))
                    .map_err(|e| plot_err(path, e))?;
            }
        }
        root.present().map_err(|e| plot_err(path, e))?;
    }
    finish(&tmp, path)
}

/// The figures of an experiment; returns their paths. `extra_rotation` adds rotation-error
/// series of methods that are no model (the classical baseline) to the rotation figures.
pub fn experiment_figures(
    out: &Path,
    reports: &[ModelReport],
    extra_rotation: &[(String, Vec<f64>)],
    units: &str,
) -> Result<Vec<PathBuf>> {
    let mut series_t = Vec::new();
    let mut series_r = Vec::new();
    let mut boxes = Vec::new();
    for r in reports {
        let mut scenes: Vec<&str> = r.results.iter().map(|x| x.scene.as_str()).collect();
        scenes.sort();
        scenes.dedup();
        for s in scenes {
            let label = if reports.len() > 1 { format!("{s} {}", r.label) } else { s.to_string() };
            let rs: Vec<_> = r.results.iter().filter(|x| x.scene == s).collect();
            series_t.push((label.clone(), rs.iter().map(|x| x.t_error).collect()));
            series_r.push((label.clone(), rs.iter().map(|x| x.r_error_deg).collect::<Vec<_>>()));
            boxes.push((label, rs.iter().map(|x| x.r_error_deg).collect()));
        }
    }
    series_r.extend(extra_rotation.iter().cloned());
    boxes.extend(extra_rotation.iter().cloned());
    let paths = [
        out.join("cumulative_rotation_error.png"),
        out.join("cumulative_translation_error.png"),
        out.join("rotation_error_boxplot.png"),
        out.join("loss_curves.png"),
    ];
    cumulative(&paths[0], "Cumulative rotation error (test pairs)", "rotation error (°)", &series_r)?;
    cumulative(
        &paths[1],
        "Cumulative translation error (test pairs)",
        &format!("translation error ({units})"),
        &series_t,
    )?;
    box_plot(&paths[2], "Rotation error per scene and model", "rotation error (°)", &boxes)?;
    let trained: Vec<&ModelReport> = reports.iter().filter(|r| !r.steps.is_empty()).collect();
    loss_curves(&paths[3], &trained)?;
    Ok(paths.to_vec())
}
