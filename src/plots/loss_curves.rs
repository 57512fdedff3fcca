//! The training curves: a row per model and stage (a stage's labels have their own units:
//! unit translations in stage 1, metric ones after), the per-step translation term of the
//! training loss with the total and the per-epoch test loss on the left, the rotation term on
//! its own scale on the right (it is a tenth of the metric translation's), each a moving
//! average so a curve shows its trend rather than each batch's draw.

use std::path::Path;

use plotters::prelude::*;

use super::{finish, plot_err, register_font, tmp_path, COLORS};
use crate::error::Result;
use crate::eval::{EpochRecord, ModelReport, StepRecord};

/// Steps in the moving average of the per-step losses.
const SMOOTHING: usize = 8;

/// One panel: a model's stage.
struct Panel<'a> {
    title: String,
    steps: Vec<&'a StepRecord>,
    epochs: Vec<&'a EpochRecord>,
}

fn panels<'a>(reports: &[&'a ModelReport]) -> Vec<Panel<'a>> {
    let mut out = Vec::new();
    for r in reports {
        let mut stages: Vec<&str> = r.steps.iter().map(|s| s.stage.as_str()).collect();
        stages.dedup();
        for stage in stages {
            let units = if stage == "1" { "unit t" } else { "metric t" };
            let name = if stage == "one" { "one stage".to_string() } else { format!("stage {stage}") };
            out.push(Panel {
                title: format!("{}: {name} ({units})", r.label),
                steps: r.steps.iter().filter(|s| s.stage == stage).collect(),
                epochs: r.history.iter().filter(|h| h.stage == stage).collect(),
            });
        }
    }
    out
}

/// The trailing moving average of `v` over up to `SMOOTHING` values.
fn smoothed(v: &[f64]) -> Vec<f64> {
    (0..v.len())
        .map(|i| {
            let from = (i + 1).saturating_sub(SMOOTHING);
            v[from..=i].iter().sum::<f64>() / (i + 1 - from) as f64
        })
        .collect()
}

/// Per-step training loss (translation, rotation, total; smoothed) and per-epoch test loss, a
/// panel per model and stage, stacked.
pub fn loss_curves(path: &Path, reports: &[&ModelReport]) -> Result<()> {
    register_font();
    let panels = panels(reports);
    let tmp = tmp_path(path);
    {
        let rows = panels.len().max(1);
        let root = BitMapBackend::new(&tmp, (1200, 300 * rows as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let areas = root.split_evenly((rows, 2));
        for (panel, pair) in panels.iter().zip(areas.chunks(2)) {
            draw_panel(path, panel, &pair[0], Term::Translation)?;
            draw_panel(path, panel, &pair[1], Term::Rotation)?;
        }
        root.present().map_err(|e| plot_err(path, e))?;
    }
    finish(&tmp, path)
}

/// Which side of a row.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Term {
    /// The translation term, the total and the test loss.
    Translation,
    /// The rotation term alone.
    Rotation,
}

fn draw_panel(
    path: &Path,
    p: &Panel,
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    term: Term,
) -> Result<()> {
    let per_epoch = p.steps.iter().filter(|s| s.epoch == p.steps[0].epoch).count().max(1);
    let x_of = |s: &StepRecord| ((s.epoch - 1) * per_epoch + s.step) as f64;
    let t: Vec<f64> = smoothed(&p.steps.iter().map(|s| s.translation).collect::<Vec<_>>());
    let q: Vec<f64> = smoothed(&p.steps.iter().map(|s| s.rotation).collect::<Vec<_>>());
    let total: Vec<f64> = t.iter().zip(&q).map(|(a, b)| a + b).collect();
    let xs: Vec<f64> = p.steps.iter().map(|s| x_of(s)).collect();
    let tests: Vec<(f64, f64)> = match term {
        Term::Translation => p.epochs.iter().map(|e| ((e.epoch * per_epoch) as f64, e.test_loss)).collect(),
        Term::Rotation => Vec::new(),
    };
    let lines = match term {
        Term::Translation => vec![("translation term", &t, COLORS[0]), ("total", &total, COLORS[2])],
        Term::Rotation => vec![("rotation term", &q, COLORS[1])],
    };
    let finite = lines.iter().flat_map(|(_, ys, _)| ys.iter()).chain(tests.iter().map(|(_, y)| y));
    let ymax = finite.filter(|v| v.is_finite()).fold(1e-6f64, |a, &b| a.max(b));
    let xmax = xs.last().copied().unwrap_or(1.0).max(1.0);
    let title = match term {
        Term::Translation => p.title.clone(),
        Term::Rotation => format!("{}: rotation", p.title.split(':').next().unwrap_or_default()),
    };
    let mut chart = ChartBuilder::on(area)
        .caption(&title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(34)
        .y_label_area_size(56)
        // Headroom above the curves for the legend.
        .build_cartesian_2d(0.0..xmax + 1.0, 0.0..ymax * 1.6)
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("loss per pair")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    for (label, ys, color) in lines {
        let pts: Vec<(f64, f64)> = xs.iter().copied().zip(ys.iter().copied()).collect();
        chart
            .draw_series(LineSeries::new(pts, color.stroke_width(2)))
            .map_err(|e| plot_err(path, e))?
            .label(format!("train {label} (mean of {SMOOTHING} steps)"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    if term == Term::Translation {
        let black = BLACK;
        chart
            .draw_series(tests.into_iter().map(|pt| Circle::new(pt, 5, black.filled())))
            .map_err(|e| plot_err(path, e))?
            .label("test loss (end of epoch)")
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, black.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::smoothed;

    #[test]
    fn moving_average_is_trailing_and_exact() {
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        let s = smoothed(&v);
        assert_eq!(s[0], 1.0);
        assert_eq!(s[1], 1.5);
        // Steps 3..=10 average to 6.5 over the last 8.
        assert_eq!(s[9], (3..=10).map(f64::from).sum::<f64>() / 8.0);
    }
}
