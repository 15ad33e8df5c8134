//! The tradeoff report's plot: max relative error against kernel time, log-log, one labelled point per
//! variant and the Pareto front joined, written as `tradeoff.svg` and `tradeoff.png` with plotters.
//!
//! Text is drawn with ab_glyph from a system TrueType font (no system font libraries), so the plot needs
//! one of [`FONT_PATHS`]; on Debian the package `fonts-dejavu-core` provides the first. Both backends
//! lay out text with it, so without a font neither file is written.

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::error::{Error, Result};
use crate::tradeoff::Report;

/// Size of the plot in pixels (the SVG uses the same user units).
pub const SIZE: (u32, u32) = (1280, 800);

/// Errors below this (in particular errors of exactly 0) are drawn at it, since a log axis has no 0.
pub const ERROR_FLOOR: f64 = 1e-17;

/// The x axis label.
pub const X_LABEL: &str = "kernel time (ms, median)";

/// The y axis label.
pub const Y_LABEL: &str = "max error / max(|ref|, 1)";

/// The TrueType fonts tried for the plot's text, in order.
pub const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

const FONT: &str = "sans-serif";
const FRONT: RGBColor = RGBColor(200, 30, 30);
const OTHER: RGBColor = RGBColor(40, 90, 180);

/// One variant as plotted.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotPoint {
    /// Variant name (the point's label).
    pub name: String,
    /// Median kernel time, ms.
    pub time_ms: f64,
    /// Max relative error, raised to [`ERROR_FLOOR`] where it is smaller.
    pub error: f64,
    /// The error was below [`ERROR_FLOOR`] (usually exactly 0) and is drawn at the floor.
    pub clamped: bool,
    /// On the Pareto front.
    pub pareto: bool,
}

/// The rows of `report` that can be plotted on log axes, and the names of those that cannot (a
/// non-finite or non-positive time, or a non-finite error).
pub fn points(report: &Report) -> (Vec<PlotPoint>, Vec<String>) {
    let mut out = Vec::new();
    let mut skipped = Vec::new();
    for r in &report.rows {
        let e = r.error.max_rel;
        if !(r.kernel_ms.is_finite() && r.kernel_ms > 0.0 && e.is_finite()) {
            skipped.push(r.variant.clone());
            continue;
        }
        out.push(PlotPoint {
            name: r.variant.clone(),
            time_ms: r.kernel_ms,
            error: e.max(ERROR_FLOOR),
            clamped: e < ERROR_FLOOR,
            pareto: r.pareto,
        });
    }
    (out, skipped)
}

/// The Pareto-front line: the front's points in increasing time (ties by increasing error).
pub fn pareto_line(points: &[PlotPoint]) -> Vec<(f64, f64)> {
    let mut line: Vec<(f64, f64)> =
        points.iter().filter(|p| p.pareto).map(|p| (p.time_ms, p.error)).collect();
    line.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    line
}

/// A log-axis range around `lo..hi` (positive), widened by `pad` on each side and to at least a
/// factor `min_ratio`.
fn log_range(lo: f64, hi: f64, pad: f64, min_ratio: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (lo / pad, hi * pad);
    if hi / lo < min_ratio {
        let mid = (lo * hi).sqrt();
        let half = min_ratio.sqrt();
        lo = mid / half;
        hi = mid * half;
    }
    (lo, hi)
}

/// Tick marks of a log axis over `lo..hi`: labelled (bold) ticks and grid-only (light) ticks.
/// Over 3 decades or more only powers of ten are labelled (every second one past 10 decades);
/// over two decades or more 1, 2 and 5 times powers of ten (over 0.7 decades also 3); otherwise
/// every integer multiple.
pub fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    if !(lo > 0.0 && hi > lo && hi.is_finite()) {
        return (Vec::new(), Vec::new());
    }
    let decades = (hi / lo).log10();
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let inside = |v: f64| v >= lo * (1.0 - 1e-12) && v <= hi * (1.0 + 1e-12);
    let (mut bold, mut light) = (Vec::new(), Vec::new());
    for k in k0..=k1 {
        let p = 10f64.powi(k);
        for m in 1..=9 {
            let v = m as f64 * p;
            if !inside(v) {
                continue;
            }
            let labelled = if decades >= 3.0 {
                m == 1 && (decades <= 10.0 || k.rem_euclid(2) == 0)
            } else if decades >= 2.0 {
                matches!(m, 1 | 2 | 5)
            } else if decades >= 0.7 {
                matches!(m, 1 | 2 | 3 | 5)
            } else {
                true
            };
            if labelled {
                bold.push(v);
            } else if decades <= 6.0 || m == 1 {
                light.push(v);
            }
        }
    }
    (bold, light)
}

fn fmt_ms(v: &f64) -> String {
    if *v < 1e-3 || *v >= 1e6 {
        return format!("{v:.0e}");
    }
    let s = format!("{v:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

fn fmt_err(v: &f64) -> String {
    format!("{v:.0e}")
}

/// A pixel rectangle, `[x0, y0, x1, y1)`.
type Rect = (i32, i32, i32, i32);

fn overlap(a: Rect, b: Rect) -> i64 {
    let w = (a.2.min(b.2) - a.0.max(b.0)).max(0) as i64;
    let h = (a.3.min(b.3) - a.1.max(b.1)).max(0) as i64;
    w * h
}

/// Small boxes every `step` pixels along the polyline `points`, so labels keep off the line.
fn segment_boxes(points: &[(i32, i32)], step: i32) -> Vec<Rect> {
    let mut out = Vec::new();
    for w in points.windows(2) {
        let ((x0, y0), (x1, y1)) = (w[0], w[1]);
        let len = (((x1 - x0) as f64).hypot((y1 - y0) as f64) / step.max(1) as f64).ceil().max(1.0) as i32;
        for k in 0..=len {
            let x = x0 + (x1 - x0) * k / len;
            let y = y0 + (y1 - y0) * k / len;
            out.push((x - 2, y - 2, x + 3, y + 3));
        }
    }
    out
}

/// Where a label goes: its top-left corner, and whether it is far enough from its point to need a
/// leader line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Placement {
    x: i32,
    y: i32,
    leader: bool,
}

/// Places one label of size `sizes[i]` beside each point `anchors[i]`, trying positions around the
/// point and then further up or down, and takes the first that overlaps no earlier label, no
/// `obstacles` and stays within `bounds` (else the one that overlaps least). Labels are placed in
/// the order of `order`.
fn place_labels(
    anchors: &[(i32, i32)],
    sizes: &[(i32, i32)],
    order: &[usize],
    obstacles: &[Rect],
    bounds: Rect,
) -> Vec<Placement> {
    let gap = 9;
    let mut placed: Vec<Option<Placement>> = vec![None; anchors.len()];
    let mut taken: Vec<Rect> = obstacles.to_vec();
    for &i in order {
        let ((px, py), (w, h)) = (anchors[i], sizes[i]);
        let mut candidates = vec![
            (px + gap, py - h / 2, false),
            (px - gap - w, py - h / 2, false),
            (px - w / 2, py - gap - h, false),
            (px - w / 2, py + gap, false),
            (px + gap / 2, py - gap / 2 - h, false),
            (px + gap / 2, py + gap / 2, false),
            (px - gap / 2 - w, py - gap / 2 - h, false),
            (px - gap / 2 - w, py + gap / 2, false),
        ];
        for k in 1..=6 {
            let dy = k * (h + 3);
            for (x, y) in [
                (px + 2 * gap, py - h / 2 - dy),
                (px + 2 * gap, py - h / 2 + dy),
                (px - 2 * gap - w, py - h / 2 - dy),
                (px - 2 * gap - w, py - h / 2 + dy),
            ] {
                candidates.push((x, y, true));
            }
        }
        let score = |&(x, y, _): &(i32, i32, bool)| {
            let r = (x, y, x + w, y + h);
            let clash: i64 = taken.iter().map(|&t| overlap(r, t)).sum();
            let outside = (w as i64 * h as i64) - overlap(r, bounds);
            clash + 4 * outside
        };
        let best = candidates
            .iter()
            .find(|c| score(c) == 0)
            .or_else(|| candidates.iter().min_by_key(|c| score(c)))
            .copied()
            .unwrap_or((px + gap, py - h / 2, false));
        taken.push((best.0, best.1, best.0 + w, best.1 + h));
        placed[i] = Some(Placement { x: best.0, y: best.1, leader: best.2 });
    }
    placed
        .into_iter()
        .zip(anchors)
        .map(|(p, &(x, y))| p.unwrap_or(Placement { x, y, leader: false }))
        .collect()
}

/// Registers the first usable font of [`FONT_PATHS`] with plotters as `sans-serif` (once per
/// process; later calls return the first call's result). [`write_plots`] calls it; a program that
/// draws other plotters charts in the same process (criterion's reports do) needs it too, since with
/// the ab_glyph feature plotters has no fonts of its own.
pub fn register_font() -> Result<()> {
    static REGISTERED: OnceLock<std::result::Result<&'static str, String>> = OnceLock::new();
    let r = REGISTERED.get_or_init(|| {
        let mut problems = Vec::new();
        for path in FONT_PATHS {
            let Ok(bytes) = std::fs::read(path) else { continue };
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            match plotters::style::register_font(FONT, FontStyle::Normal, bytes) {
                Ok(()) => return Ok(path),
                Err(_) => problems.push(format!("{path} is not a usable TrueType font")),
            }
        }
        let found = if problems.is_empty() { "none exists".to_string() } else { problems.join("; ") };
        Err(format!(
            "the tradeoff plot needs a TrueType font at one of {}: {found}; install one with `apt-get install fonts-dejavu-core`",
            FONT_PATHS.join(", ")
        ))
    });
    match r {
        Ok(_) => Ok(()),
        Err(msg) => Err(Error::Usage(msg.clone())),
    }
}

fn draw_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> Error {
    Error::Usage(format!("drawing the tradeoff plot: {e}"))
}

/// Draws the plot of `report` on `root`.
fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, report: &Report) -> Result<()> {
    let e = draw_error::<DB::ErrorType>;
    root.fill(&WHITE).map_err(e)?;
    let (pts, skipped) = points(report);
    let any_clamped = pts.iter().any(|p| p.clamped);

    let (tmin, tmax) =
        pts.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(p.time_ms), b.max(p.time_ms)));
    let (emin, emax) = pts.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(p.error), b.max(p.error)));
    let (x0, x1) = if pts.is_empty() { (1.0, 10.0) } else { log_range(tmin, tmax, 1.25, 4.0) };
    let (y0, y1) = if pts.is_empty() { (1e-8, 1.0) } else { log_range(emin, emax, 4.0, 100.0) };
    let (xb, xl) = log_ticks(x0, x1);
    let (yb, yl) = log_ticks(y0, y1);

    let notes = {
        let mut n = vec![format!(
            "Red: the Pareto front (no other variant is at least as fast and as accurate, and better in one), joined in time order. \
             Time: {}; error: against the f64 CPU reference.",
            if report.repeat == 1 {
                "one run".to_string()
            } else {
                format!("median of {} interleaved runs", report.repeat)
            }
        )];
        if any_clamped {
            n.push(format!("Errors below {ERROR_FLOOR:.0e} (exactly 0) are plotted at {ERROR_FLOOR:.0e}."));
        }
        if !skipped.is_empty() {
            n.push(format!("Not plotted (non-finite or zero time or error): {}.", skipped.join(", ")));
        }
        n
    };
    let note_h = 12 + 20 * notes.len() as u32;
    let (main, note_area) = root.split_vertically(SIZE.1.saturating_sub(note_h));

    let title = format!(
        "Speed against accuracy on {}: {}x{} G-buffer, {} lights",
        report.device, report.size[0], report.size[1], report.lights
    );
    let y_desc = if any_clamped {
        format!("{Y_LABEL}  (0 plotted as {ERROR_FLOOR:.0e})")
    } else {
        Y_LABEL.to_string()
    };
    let mut chart = ChartBuilder::on(&main)
        .caption(title, (FONT, 24))
        .margin(16)
        .margin_right(30)
        .x_label_area_size(56)
        .y_label_area_size(84)
        .build_cartesian_2d(
            (x0..x1).log_scale().with_key_points(xb).with_light_points(xl),
            (y0..y1).log_scale().with_key_points(yb).with_light_points(yl),
        )
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(X_LABEL)
        .y_desc(y_desc)
        .x_label_formatter(&fmt_ms)
        .y_label_formatter(&fmt_err)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .bold_line_style(RGBColor(205, 205, 205))
        .light_line_style(RGBColor(238, 238, 238))
        .draw()
        .map_err(e)?;

    let line = pareto_line(&pts);
    chart
        .draw_series(LineSeries::new(line.clone(), FRONT.stroke_width(2)))
        .map_err(e)?
        .label("Pareto front")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], FRONT.stroke_width(2)));
    chart
        .draw_series(
            pts.iter().filter(|p| !p.pareto).map(|p| Circle::new((p.time_ms, p.error), 5, OTHER.filled())),
        )
        .map_err(e)?
        .label("dominated variant")
        .legend(|(x, y)| Circle::new((x + 12, y), 5, OTHER.filled()));
    chart
        .draw_series(
            pts.iter().filter(|p| p.pareto).map(|p| Circle::new((p.time_ms, p.error), 6, FRONT.filled())),
        )
        .map_err(e)?
        .label("variant on the front")
        .legend(|(x, y)| Circle::new((x + 12, y), 6, FRONT.filled()));

    // The legend goes into the plot corner with the fewest points; the labels avoid it and each other.
    let (xr, yr) = chart.plotting_area().get_pixel_range();
    let bounds: Rect = (xr.start, yr.start, xr.end, yr.end);
    let anchors: Vec<(i32, i32)> = pts.iter().map(|p| chart.backend_coord(&(p.time_ms, p.error))).collect();
    let (lw, lh) = (230, 84);
    let corners = [
        (SeriesLabelPosition::UpperRight, (bounds.2 - lw - 8, bounds.1 + 8)),
        (SeriesLabelPosition::LowerLeft, (bounds.0 + 8, bounds.3 - lh - 8)),
        (SeriesLabelPosition::UpperLeft, (bounds.0 + 8, bounds.1 + 8)),
        (SeriesLabelPosition::LowerRight, (bounds.2 - lw - 8, bounds.3 - lh - 8)),
    ];
    let near = |(x, y): (i32, i32)| {
        let r = (x - 120, y - 30, x + lw + 120, y + lh + 30);
        anchors.iter().filter(|&&(px, py)| px >= r.0 && px < r.2 && py >= r.1 && py < r.3).count()
    };
    let (legend_pos, legend_xy) = corners
        .iter()
        .min_by_key(|(_, xy)| near(*xy))
        .map(|(p, xy)| (p.clone(), *xy))
        .unwrap_or(corners[0].clone());
    chart
        .configure_series_labels()
        .position(legend_pos)
        .margin(8)
        .label_font((FONT, 15))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(160, 160, 160))
        .draw()
        .map_err(e)?;

    let style = TextStyle::from((FONT, 15).into_font()).color(&BLACK);
    let mut sizes = Vec::with_capacity(pts.len());
    for p in &pts {
        let (w, h) = main.estimate_text_size(&p.name, &style).map_err(e)?;
        sizes.push((w as i32, h as i32));
    }
    let mut obstacles: Vec<Rect> = anchors.iter().map(|&(x, y)| (x - 7, y - 7, x + 8, y + 8)).collect();
    obstacles.push((legend_xy.0, legend_xy.1, legend_xy.0 + lw, legend_xy.1 + lh));
    let line_px: Vec<(i32, i32)> = line.iter().map(|p| chart.backend_coord(p)).collect();
    obstacles.extend(segment_boxes(&line_px, 6));
    let mut order: Vec<usize> = (0..pts.len()).collect();
    order.sort_by(|&a, &b| pts[b].pareto.cmp(&pts[a].pareto).then(pts[a].time_ms.total_cmp(&pts[b].time_ms)));
    let placements = place_labels(&anchors, &sizes, &order, &obstacles, bounds);
    for ((p, pl), (&(ax, ay), &(w, h))) in pts.iter().zip(&placements).zip(anchors.iter().zip(&sizes)) {
        if pl.leader {
            let tx = if pl.x > ax { pl.x - 2 } else { pl.x + w + 2 };
            let ty = pl.y + h / 2;
            main.draw(&PathElement::new(vec![(ax, ay), (tx, ty)], RGBColor(150, 150, 150))).map_err(e)?;
        }
        let color = if p.pareto { FRONT } else { BLACK };
        main.draw(&Text::new(p.name.clone(), (pl.x, pl.y), style.color(&color))).map_err(e)?;
    }

    let note_style = TextStyle::from((FONT, 14).into_font()).color(&RGBColor(60, 60, 60));
    for (i, n) in notes.iter().enumerate() {
        note_area.draw(&Text::new(n.clone(), (20, 4 + 20 * i as i32), note_style.clone())).map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Renders the plot of `report` as an SVG document.
pub fn render_svg(report: &Report) -> Result<String> {
    register_font()?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        draw(&root, report)?;
    }
    Ok(svg)
}

/// Renders the plot of `report` as RGB8 pixels of [`SIZE`].
pub fn render_rgb(report: &Report) -> Result<Vec<u8>> {
    register_font()?;
    let mut rgb = vec![0u8; SIZE.0 as usize * SIZE.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
        draw(&root, report)?;
    }
    Ok(rgb)
}

/// The plot of `report` as the bytes of an SVG file and of a PNG file.
pub fn plot_files(report: &Report) -> Result<(String, Vec<u8>)> {
    let svg = render_svg(report)?;
    let rgb = render_rgb(report)?;
    let rgba: Vec<u8> = rgb.chunks_exact(3).flat_map(|c| [c[0], c[1], c[2], 255]).collect();
    let png = crate::io::png::encode(SIZE.0, SIZE.1, &rgba)?;
    Ok((svg, png))
}

/// Writes `tradeoff.svg` and `tradeoff.png` into `dir` (which must exist), both or neither.
pub fn write_plots(report: &Report, dir: &Path) -> Result<()> {
    let (svg, png) = plot_files(report)?;
    let (svg_path, png_path) = (dir.join("tradeoff.svg"), dir.join("tradeoff.png"));
    crate::io::write_all_atomic(&[(&svg_path, svg.as_bytes()), (&png_path, &png)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_cover_short_and_long_ranges() {
        let (b, l) = log_ticks(12.0, 40.0);
        assert_eq!(b.len(), 3, "{b:?}"); // 20, 30, 40
        assert!(l.is_empty());
        let (b, l) = log_ticks(0.8, 90.0);
        assert!(b.iter().any(|&v| (v - 1.0).abs() < 1e-12) && b.iter().any(|&v| (v - 50.0).abs() < 1e-9));
        assert!(!l.is_empty());
        let (b, _) = log_ticks(1e-17, 1e-1);
        assert!(b.len() >= 7 && b.len() <= 9, "{b:?}");
        assert!(log_ticks(0.0, 1.0).0.is_empty());
    }

    #[test]
    fn ranges_are_widened() {
        let (a, b) = log_range(5.0, 5.0, 1.25, 4.0);
        assert!((b / a - 4.0).abs() < 1e-9 && a < 5.0 && b > 5.0);
        let (a, b) = log_range(1.0, 100.0, 2.0, 4.0);
        assert_eq!((a, b), (0.5, 200.0));
    }

    #[test]
    fn labels_do_not_overlap_for_a_cluster() {
        let anchors: Vec<(i32, i32)> = (0..8).map(|i| (400 + i, 300 + 2 * i)).collect();
        let sizes = vec![(120, 16); 8];
        let order: Vec<usize> = (0..8).collect();
        let obstacles: Vec<Rect> = anchors.iter().map(|&(x, y)| (x - 7, y - 7, x + 8, y + 8)).collect();
        let p = place_labels(&anchors, &sizes, &order, &obstacles, (0, 0, 1000, 700));
        let boxes: Vec<Rect> = p.iter().map(|q| (q.x, q.y, q.x + 120, q.y + 16)).collect();
        for (i, &a) in boxes.iter().enumerate() {
            for (j, &b) in boxes[..i].iter().enumerate() {
                assert_eq!(overlap(a, b), 0, "labels {i} and {j}: {a:?} {b:?}");
            }
            for o in &obstacles {
                assert_eq!(overlap(a, *o), 0, "label {i} covers a point");
            }
        }
    }

    #[test]
    fn line_boxes_follow_the_line() {
        let b = segment_boxes(&[(0, 0), (60, 0), (60, 30)], 6);
        assert!(b.len() >= 15);
        assert!(b.iter().all(|r| r.0 >= -2 && r.2 <= 63 && r.1 >= -2 && r.3 <= 33));
        assert!(b.iter().any(|r| overlap(*r, (29, -1, 31, 1)) > 0));
        assert!(segment_boxes(&[(5, 5)], 6).is_empty());
    }

    #[test]
    fn labels_stay_inside() {
        let p = place_labels(&[(995, 10)], &[(100, 16)], &[0], &[], (0, 0, 1000, 700));
        assert!(p[0].x + 100 <= 1000 && p[0].y >= 0, "{:?}", p[0]);
    }
}
