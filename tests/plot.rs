//! The tradeoff plot: a real (tiny) tradeoff run on a validated device drawn to SVG and PNG, and the
//! Pareto line's ordering on a hand-made report.

mod common;

use vkphong::metrics::ErrorStats;
use vkphong::plot::{self, PlotPoint};
use vkphong::tradeoff::{Report, Row};

fn row(name: &str, kernel_ms: f64, max_rel: f64, pareto: bool) -> Row {
    Row {
        variant: name.into(),
        kernel_ms,
        speedup: 1.0,
        mevals_per_s: 1.0,
        error: ErrorStats { max_rel, ..Default::default() },
        pareto,
        culling: None,
    }
}

fn report(rows: Vec<Row>) -> Report {
    Report { device: "test device".into(), size: [32, 18], lights: 5, repeat: 1, rows }
}

#[test]
fn plot_of_a_real_tradeoff_run() {
    let Some(mut engine) = common::engine("plot_of_a_real_tradeoff_run") else { return };
    let (w, h) = (32, 18);
    let g = vkphong::synthetic::gbuffer(w, h);
    let scene = vkphong::synthetic::scene(4, 1, w as f64 / h as f64);
    let variants = vkphong::tradeoff::variants(
        Some(vkphong::synthetic::view_proj(w, h, 1.0)),
        engine.device().info().features,
        scene.materials.len(),
    );
    let report = vkphong::tradeoff::run(&mut engine, &g, &scene, &variants, 1, &mut |_, _, _| {})
        .expect("tradeoff run");
    common::assert_no_validation_messages(engine.device());
    assert_eq!(report.rows.len(), variants.len());

    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("plot-test");
    std::fs::create_dir_all(&dir).expect("create the output folder");
    for f in ["tradeoff.svg", "tradeoff.png"] {
        let _ = std::fs::remove_file(dir.join(f));
    }
    plot::write_plots(&report, &dir).expect("write the plots");

    let (pw, ph, rgba) = vkphong::io::png::read(&dir.join("tradeoff.png")).expect("decode the PNG");
    assert_eq!((pw, ph), plot::SIZE);
    let mut colours: Vec<u32> =
        rgba.chunks_exact(4).map(|p| u32::from_le_bytes([p[0], p[1], p[2], p[3]])).collect();
    colours.sort_unstable();
    colours.dedup();
    assert!(colours.len() > 50, "the PNG has only {} distinct colours", colours.len());
    let non_white = rgba.chunks_exact(4).filter(|p| p[..3] != [255, 255, 255]).count();
    assert!(non_white > 5000, "only {non_white} non-white pixels");

    let svg = std::fs::read_to_string(dir.join("tradeoff.svg")).expect("read the SVG");
    assert!(svg.starts_with("<svg"), "not an SVG document");
    for label in [plot::X_LABEL, plot::Y_LABEL, report.device.as_str()] {
        assert!(svg.contains(label), "the SVG lacks {label:?}");
    }
    for r in &report.rows {
        assert!(svg.contains(&r.variant), "the SVG lacks the variant {:?}", r.variant);
    }
    println!("plots in {}", dir.display());
}

#[test]
fn pareto_line_runs_in_time_order() {
    let rep = report(vec![
        row("slow exact", 30.0, 1e-15, true),
        row("fast rough", 5.0, 1e-2, true),
        row("dominated", 20.0, 1e-3, false),
        row("middle", 10.0, 1e-7, true),
        row("tie slower error", 10.0, 1e-6, true),
    ]);
    let (points, skipped) = plot::points(&rep);
    assert!(skipped.is_empty());
    let line = plot::pareto_line(&points);
    assert_eq!(line, vec![(5.0, 1e-2), (10.0, 1e-7), (10.0, 1e-6), (30.0, 1e-15)]);
}

#[test]
fn zero_and_non_finite_errors() {
    let rep = report(vec![
        row("exact", 3.0, 0.0, true),
        row("broken", 1.0, f64::NAN, false),
        row("no timer", 0.0, 1e-3, false),
    ]);
    let (points, skipped) = plot::points(&rep);
    assert_eq!(
        points,
        vec![PlotPoint {
            name: "exact".into(),
            time_ms: 3.0,
            error: plot::ERROR_FLOOR,
            clamped: true,
            pareto: true
        }]
    );
    assert_eq!(skipped, vec!["broken".to_string(), "no timer".to_string()]);
}

#[test]
fn plot_of_a_report_with_a_zero_error() {
    let rep = report(vec![
        row("exact", 3.0, 0.0, true),
        row("rough", 1.0, 1e-3, true),
        row("other", 2.0, 1e-2, false),
    ]);
    // Needs a font (fonts-dejavu-core), not a device; the error names the package.
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("plot-zero");
    std::fs::create_dir_all(&dir).expect("create the output folder");
    plot::write_plots(&rep, &dir).unwrap_or_else(|e| panic!("write the plots: {e}"));
    let svg = std::fs::read_to_string(dir.join("tradeoff.svg")).expect("read the SVG");
    assert!(svg.contains("0 plotted as 1e-17"), "the clamp is not stated");
    for name in ["exact", "rough", "other", plot::X_LABEL] {
        assert!(svg.contains(name), "the SVG lacks {name:?}");
    }
}
