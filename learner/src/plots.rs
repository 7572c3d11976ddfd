//! Learning-curve pictures (plotters): evaluation return and true EMD against env steps.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::run_dir::Row;

/// DejaVu Sans (see assets/DejaVuSans-LICENSE.txt), embedded so plots need no system fonts.
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Registration fails only for bytes that are not a font; these are a known-good TTF.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

type Series = Vec<(f64, f64)>;

fn series(rows: &[Row], column: &str) -> Series {
    rows.iter()
        .filter_map(|r| Some((r.get("env_steps")?, r.get(column)?)))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    data: &Series,
    color: RGBColor,
) -> Result<(), String> {
    let x_max = data.iter().map(|p| p.0).fold(1.0, f64::max);
    let (mut y_min, mut y_max) =
        data.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    if !y_min.is_finite() {
        (y_min, y_max) = (0.0, 1.0);
    }
    let pad = ((y_max - y_min) * 0.05).max(1e-6);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..x_max, (y_min - pad)..(y_max + pad))
        .map_err(|e| e.to_string())?;
    chart.configure_mesh().x_desc("env steps").draw().map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(data.iter().copied(), color.stroke_width(2)))
        .map_err(|e| e.to_string())?;
    chart.draw_series(data.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(|e| e.to_string())?;
    Ok(())
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, rows: &[Row], title: &str) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(|e| e.to_string())?;
    let areas = root.split_evenly((1, 3));
    panel(&areas[0], "evaluation return", &series(rows, "eval_return"), BLUE)?;
    panel(&areas[1], "true EMD to the demonstrations", &series(rows, "eval_emd"), RED)?;
    panel(&areas[2], "BC error", &series(rows, "bc_error"), RGBColor(0, 128, 0))?;
    root.present().map_err(|e| e.to_string())
}

/// Writes `<stem>.png` and `<stem>.svg`.
pub fn learning_curves(rows: &[Row], title: &str, stem: &Path) -> Result<(), String> {
    register_font();
    let png = stem.with_extension("png");
    draw(BitMapBackend::new(&png, (1500, 450)).into_drawing_area(), rows, title)?;
    let svg = stem.with_extension("svg");
    draw(SVGBackend::new(&svg, (1500, 450)).into_drawing_area(), rows, title)
}

/// One curve of a comparison plot.
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// Evaluation return of several runs against env steps, with an optional reference level (the
/// expert's return), as `<stem>.png` and `<stem>.svg`.
pub fn compare_returns(
    curves: &[Curve],
    reference: Option<(&str, f64)>,
    title: &str,
    stem: &Path,
) -> Result<(), String> {
    register_font();
    fn draw_compare<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        curves: &[Curve],
        reference: Option<(&str, f64)>,
        title: &str,
    ) -> Result<(), String> {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let all = curves.iter().flat_map(|c| c.points.iter().copied());
        let x_max = all.clone().map(|p| p.0).fold(1.0, f64::max);
        let ys = all.map(|p| p.1).chain(reference.map(|r| r.1));
        let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| (lo.min(y), hi.max(y)));
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
        let pad = ((hi - lo) * 0.05).max(1e-6);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("env steps")
            .y_desc("evaluation return")
            .draw()
            .map_err(|e| e.to_string())?;
        let palette = [BLUE, RED, RGBColor(0, 128, 0), MAGENTA];
        for (i, c) in curves.iter().enumerate() {
            let color = palette[i % palette.len()];
            chart
                .draw_series(LineSeries::new(c.points.iter().copied(), color.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(c.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        if let Some((label, level)) = reference {
            chart
                .draw_series(LineSeries::new(vec![(0.0, level), (x_max, level)], BLACK.stroke_width(1)))
                .map_err(|e| e.to_string())?
                .label(label.to_string())
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())
    }
    let png = stem.with_extension("png");
    draw_compare(BitMapBackend::new(&png, (900, 550)).into_drawing_area(), curves, reference, title)?;
    let svg = stem.with_extension("svg");
    draw_compare(SVGBackend::new(&svg, (900, 550)).into_drawing_area(), curves, reference, title)
}

/// Reads `(env_steps, column)` points from a run's `metrics.csv`.
pub fn read_csv_series(path: &Path, column: &str) -> Result<Vec<(f64, f64)>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> =
        lines.next().ok_or_else(|| format!("{} is empty", path.display()))?.split(',').collect();
    let find = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| format!("{} has no column {name}", path.display()))
    };
    let (xi, yi) = (find("env_steps")?, find(column)?);
    Ok(lines
        .filter_map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            Some((cells.get(xi)?.parse().ok()?, cells.get(yi)?.parse().ok()?))
        })
        .collect())
}
