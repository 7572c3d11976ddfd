//! Learning-curve pictures (plotters): evaluation return and true EMD against env steps.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::run_dir::Row;

/// DejaVu Sans (see assets/DejaVuSans-LICENSE.txt), embedded so plots need no system fonts.
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded DejaVu Sans as plotters' "sans-serif" (once per process). Every plot
/// here calls it; other crates drawing with plotters call it before their first text.
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Registration fails only for bytes that are not a font; these are a known-good TTF.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// An env-steps tick label: `0`, `500`, `2.5k`, `50k`, `150k`, `1.5M`, `2B` (at most two decimals,
/// trailing zeros dropped), never `50000.0`.
pub fn format_steps(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    const UNITS: [(f64, &str); 4] = [(1.0, ""), (1e3, "k"), (1e6, "M"), (1e9, "B")];
    let round2 = |v: f64| (v * 100.0).round() / 100.0;
    // The largest unit not above |x|, one up where the mantissa rounds to 1000 (`1M`, not `1000k`).
    let mut u = UNITS.iter().rposition(|unit| x.abs() >= unit.0).unwrap_or(0);
    if u + 1 < UNITS.len() && round2(x.abs() / UNITS[u].0) >= 1000.0 {
        u += 1;
    }
    let pick = UNITS[u];
    format!("{}{}", trim_number(format!("{:.2}", round2(x / pick.0))), pick.1)
}

/// A formatted decimal without trailing zeros or a bare sign: `2.50` -> `2.5`, `3.00` -> `3`,
/// `-0.00` -> `0`.
fn trim_number(mut s: String) -> String {
    if s.contains('.') {
        while s.ends_with('0') {
            s.pop();
        }
        if s.ends_with('.') {
            s.pop();
        }
    }
    if s == "-0" {
        s = "0".into();
    }
    s
}

/// A value tick label on an axis spanning `span`: about three significant digits of the span,
/// trailing zeros dropped (`1000`, `0.25`, `-0.4`), never `1000.0`.
pub fn format_value(y: f64, span: f64) -> String {
    let decimals =
        if span > 0.0 && span.is_finite() { (2 - span.log10().floor() as i64).clamp(0, 6) } else { 3 };
    trim_number(format!("{y:.*}", decimals as usize))
}

type Series = Vec<(f64, f64)>;

fn series(rows: &[Row], column: &str) -> Series {
    rows.iter()
        .filter_map(|r| Some((r.get("env_steps")?, r.get(column)?)))
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

/// One panel of the learning curves: its caption, y-axis name, metrics column and colour.
struct PanelSpec {
    caption: &'static str,
    y_desc: &'static str,
    column: &'static str,
    color: RGBColor,
}

const PANELS: [PanelSpec; 3] = [
    PanelSpec { caption: "evaluation return", y_desc: "return", column: "eval_return", color: BLUE },
    PanelSpec { caption: "true EMD to the demonstrations", y_desc: "EMD", column: "eval_emd", color: RED },
    PanelSpec { caption: "BC error", y_desc: "action MSE", column: "bc_error", color: RGBColor(0, 128, 0) },
];

/// The panels to draw: the return always, the others where the run logged them (an expert
/// trained on the env reward has no demonstrations, so no EMD and no BC error: no empty panels).
fn panels_with_data(rows: &[Row]) -> Vec<(&'static PanelSpec, Series)> {
    PANELS
        .iter()
        .enumerate()
        .map(|(i, spec)| (i, spec, series(rows, spec.column)))
        .filter(|(i, _, data)| *i == 0 || !data.is_empty())
        .map(|(_, spec, data)| (spec, data))
        .collect()
}

const PANEL_WIDTH: u32 = 500;
const PANEL_HEIGHT: u32 = 450;

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    spec: &PanelSpec,
    data: &Series,
) -> Result<(), String> {
    let (caption, color) = (spec.caption, spec.color);
    let x_max = data.iter().map(|p| p.0).fold(1.0, f64::max);
    let (mut y_min, mut y_max) =
        data.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    if !y_min.is_finite() {
        (y_min, y_max) = (0.0, 1.0);
    }
    let pad = ((y_max - y_min) * 0.05).max(1e-6);
    let span = y_max - y_min + 2.0 * pad;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 20))
        .margin(10)
        .margin_right(24)
        .x_label_area_size(35)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..x_max, (y_min - pad)..(y_max + pad))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_labels(5)
        .x_label_formatter(&|x| format_steps(*x))
        .y_label_formatter(&|y| format_value(*y, span))
        .label_style(("sans-serif", 14))
        .x_desc("env steps")
        .y_desc(spec.y_desc)
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(data.iter().copied(), color.stroke_width(2)))
        .map_err(|e| e.to_string())?;
    chart.draw_series(data.iter().map(|&p| Circle::new(p, 3, color.filled()))).map_err(|e| e.to_string())?;
    Ok(())
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, rows: &[Row], title: &str) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(|e| e.to_string())?;
    let panels = panels_with_data(rows);
    let areas = root.split_evenly((1, panels.len()));
    for (area, (spec, data)) in areas.iter().zip(&panels) {
        panel(area, spec, data)?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Writes `<stem>.png` and `<stem>.svg`: one panel per logged curve, 500 px wide each.
pub fn learning_curves(rows: &[Row], title: &str, stem: &Path) -> Result<(), String> {
    register_font();
    let size = (PANEL_WIDTH * panels_with_data(rows).len() as u32, PANEL_HEIGHT);
    let png = stem.with_extension("png");
    draw(BitMapBackend::new(&png, size).into_drawing_area(), rows, title)?;
    let svg = stem.with_extension("svg");
    draw(SVGBackend::new(&svg, size).into_drawing_area(), rows, title)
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
        let span = hi - lo + 2.0 * pad;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .margin_right(24)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_labels(7)
            .x_label_formatter(&|x| format_steps(*x))
            .y_label_formatter(&|y| format_value(*y, span))
            .label_style(("sans-serif", 15))
            .x_desc("env steps")
            .y_desc("evaluation return")
            .axis_desc_style(("sans-serif", 17))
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
            .label_font(("sans-serif", 15))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_steps_reads_like_a_person_writes_steps() {
        let cases = [
            (0.0, "0"),
            (-0.0, "0"),
            (500.0, "500"),
            (999.0, "999"),
            (1000.0, "1k"),
            (2500.0, "2.5k"),
            (50_000.0, "50k"),
            (100_000.0, "100k"),
            (150_000.0, "150k"),
            (200_000.0, "200k"),
            (999_999.0, "1M"),
            (1_000_000.0, "1M"),
            (1_500_000.0, "1.5M"),
            (1_250_000.0, "1.25M"),
            (2e9, "2B"),
            (12.5, "12.5"),
            (-50_000.0, "-50k"),
        ];
        for (x, want) in cases {
            assert_eq!(format_steps(x), want, "format_steps({x})");
        }
    }

    #[test]
    fn format_value_drops_float_noise() {
        assert_eq!(format_value(1000.0, 1100.0), "1000");
        assert_eq!(format_value(0.25, 0.5), "0.25");
        assert_eq!(format_value(-0.4, 0.6), "-0.4");
        assert_eq!(format_value(-0.0001, 0.5), "0");
        assert_eq!(format_value(2.5, 0.0), "2.5");
    }

    fn rows() -> Vec<Row> {
        (0..=40)
            .map(|i| {
                let mut r = Row::default();
                let x = i as f64 * 5000.0;
                r.set("env_steps", x).set("eval_return", 1000.0 * (1.0 - (-x / 50_000.0).exp()));
                r.set("eval_emd", 10.0 * (-x / 60_000.0).exp()).set("bc_error", 0.5 * (-x / 80_000.0).exp());
                r
            })
            .collect()
    }

    #[test]
    fn learning_curves_and_comparison_write_png_and_svg() {
        let dir = tempfile::tempdir().unwrap();
        let stem = dir.path().join("learning_curves");
        learning_curves(&rows(), "cemd4 on hopper", &stem).unwrap();
        let curves = vec![Curve { label: "agent".into(), points: series(&rows(), "eval_return") }];
        let cmp = dir.path().join("compare");
        compare_returns(&curves, Some(("expert", 1000.0)), "quickstart", &cmp).unwrap();
        for f in ["learning_curves.png", "learning_curves.svg", "compare.png", "compare.svg"] {
            let len = std::fs::metadata(dir.path().join(f)).unwrap().len();
            assert!(len > 1000, "{f} is {len} bytes");
        }
        // Step ticks are formatted, not floats.
        let svg = std::fs::read_to_string(dir.path().join("learning_curves.svg")).unwrap();
        let ticks: Vec<&str> = svg.lines().map(str::trim).filter(|l| l.ends_with('k')).collect();
        assert!(ticks.contains(&"100k"), "no formatted step ticks in the svg: {ticks:?}");
        assert!(!svg.contains("50000.0"), "float step ticks in the svg");
        // A run without demonstrations (an expert) draws its return alone, not two empty panels.
        let expert_rows: Vec<Row> = rows()
            .into_iter()
            .map(|r| {
                let mut e = Row::default();
                e.set("env_steps", r.get("env_steps").unwrap())
                    .set("eval_return", r.get("eval_return").unwrap());
                e
            })
            .collect();
        assert_eq!(panels_with_data(&rows()).len(), 3);
        assert_eq!(panels_with_data(&expert_rows).len(), 1);
        let expert = dir.path().join("expert_curves");
        learning_curves(&expert_rows, "expert on hopper", &expert).unwrap();
        let svg = std::fs::read_to_string(expert.with_extension("svg")).unwrap();
        assert!(svg.contains("evaluation return") && !svg.contains("BC error"), "expert panels: {svg:.200}");
        assert!(svg.contains("width=\"500\""), "one 500 px panel");
        if let Ok(keep) = std::env::var("CEMD_KEEP_PLOTS") {
            for f in ["learning_curves.png", "compare.png", "expert_curves.png"] {
                std::fs::copy(dir.path().join(f), std::path::Path::new(&keep).join(f)).unwrap();
            }
        }
    }
}
