//! Rendered styles for the texture-invariance test: a style changes the look, never the
//! geometry or the poses; a styled test set has the test images and both label files; the
//! styled report has a block and a box plot per style.

use std::path::Path;

use relmobnet::data::synth::{self, Style, SynthConfig, World};
use relmobnet::eval::{self, ModelReport, PairResult};
use relmobnet::report::styled::{write_styled, StyledBlock};

fn config(style: Style) -> SynthConfig {
    SynthConfig {
        width: 64,
        height: 36,
        train_sequences: 1,
        test_sequences: 1,
        frames_per_sequence: 4,
        supersample: 1,
        style,
        render_train: style == Style::Original,
        ..Default::default()
    }
}

fn mean_abs_difference(a: &Path, b: &Path) -> f64 {
    let (a, b) = (image::open(a).unwrap().to_rgb8(), image::open(b).unwrap().to_rgb8());
    assert_eq!(a.dimensions(), b.dimensions());
    let sum: f64 = a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum();
    sum / a.as_raw().len() as f64
}

#[test]
fn styles_change_the_look_but_not_the_geometry_or_the_poses() {
    let root = std::env::temp_dir().join(format!("relmobnet-styles-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let dir = |s: Style| root.join(s.name());
    synth::write_scene(&dir(Style::Original), &config(Style::Original)).unwrap();
    let labels = |s: Style, f: &str| std::fs::read(dir(s).join(f)).unwrap();
    for style in Style::CHANGED {
        synth::write_scene(&dir(style), &config(style)).unwrap();
        for f in ["dataset_train.txt", "dataset_test.txt"] {
            assert_eq!(labels(style, f), labels(Style::Original, f), "{}: {f} differs", style.name());
        }
        assert!(!dir(style).join("seq1").exists(), "a styled test set has no training images");
        for i in 1..=4 {
            let name = format!("seq2/frame{i:05}.png");
            let d = mean_abs_difference(&dir(Style::Original).join(&name), &dir(style).join(&name));
            // 8 grey levels on average: far above PNG's exactness (0) and the look visibly changed.
            assert!(d > 8.0, "{} {name}: mean difference {d:.1} grey levels", style.name());
        }
        let (a, b) = (World::square(), style.apply(&World::square()));
        for (x, y) in a.facades.iter().zip(&b.facades) {
            assert_eq!((x.axis, x.coord, x.from, x.to, x.height), (y.axis, y.coord, y.from, y.to, y.height));
        }
        assert_eq!((a.fountain_min, a.fountain_max), (b.fountain_min, b.fountain_max));
    }
    // The original style renders what the renderer always rendered.
    let again = image::RgbImage::from_raw(
        64,
        36,
        Style::Original.apply(&World::square()).render(
            &relmobnet::data::cambridge::Scene::open(&dir(Style::Original), Default::default()).unwrap().test[0].pose,
            64,
            36,
            1,
        ),
    )
    .unwrap();
    assert_eq!(again, image::open(dir(Style::Original).join("seq2/frame00001.png")).unwrap().to_rgb8());
    // Posterised colours take four levels per channel.
    let levels: std::collections::BTreeSet<u8> = image::open(dir(Style::Posterised).join("seq2/frame00001.png"))
        .unwrap()
        .to_rgb8()
        .as_raw()
        .iter()
        .copied()
        .collect();
    assert!(levels.len() <= 4, "{levels:?}");
    std::fs::remove_dir_all(&root).unwrap();
}

fn report(label: &str, scene: &str, r_error: f64) -> ModelReport {
    let truth = relmobnet::pose::RelPose { translation: glam::DVec3::X, rotation: glam::DQuat::IDENTITY };
    let q = glam::DQuat::from_rotation_z(r_error.to_radians());
    let results: Vec<PairResult> =
        (0..3).map(|_| PairResult::new(scene, "a", "b", &truth, [1.0, 0.5, 0.0], relmobnet::pose::wxyz(q))).collect();
    ModelReport { label: label.into(), summaries: eval::summarize(&results), results, history: vec![], steps: vec![] }
}

#[test]
fn the_styled_report_has_a_block_and_a_box_plot_per_style() {
    let root = std::env::temp_dir().join(format!("relmobnet-styled-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let original = root.join("scene");
    synth::write_scene(&original, &config(Style::Original)).unwrap();
    let mut blocks = Vec::new();
    for (i, style) in Style::CHANGED.into_iter().enumerate() {
        let scene = root.join(format!("scene-{}", style.name()));
        synth::write_scene(&scene, &config(style)).unwrap();
        let reports = vec![report("two-stage", "s", 10.0 + i as f64), report("one-stage", "s", 20.0 + i as f64)];
        blocks.push(StyledBlock { style, scene, reports });
    }
    let models = vec![report("two-stage", "s", 5.0), report("one-stage", "s", 6.0)];
    let out = root.join("report");
    std::fs::create_dir_all(&out).unwrap();
    let (compact, figures) = write_styled(&out, &original, &models, &blocks, "m").unwrap();
    assert!(compact.contains("| original | 0.500 / 5.00° | 0.500 / 6.00° |"), "{compact}");
    assert!(compact.contains("| posterised | 0.500 / 13.00° | 0.500 / 23.00° |"), "{compact}");
    let full = std::fs::read_to_string(out.join("styled.md")).unwrap();
    for style in Style::CHANGED {
        assert!(full.contains(&format!("### {}", style.name())), "{full}");
        assert!(out.join(format!("rotation_boxplot_{}.png", style.name())).is_file());
    }
    let csv = std::fs::read_to_string(out.join("styled.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * Style::CHANGED.len(), "{csv}");
    let examples = image::open(out.join("style_examples.png")).unwrap();
    assert_eq!(examples.width(), 5 * 64 + 4 * 8, "the original and four styles");
    assert_eq!(figures.len(), Style::CHANGED.len() + 1);
    std::fs::remove_dir_all(&root).unwrap();
}
