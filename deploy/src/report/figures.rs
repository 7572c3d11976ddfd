//! The report's figures: learning curves per task, Figure 2 (`r_g - r_gUB` per CEMD variant) and Figure 3
//! (return and BC error, cemd1 against cemd4). Each curve is the mean over seeds with a min-max
//! band, drawn with plotters as PNG and SVG.

use std::path::Path;

use cemd_learner::plots::{format_steps, format_value, register_font};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::stats::mean;
use super::tables::{untrained_levels, CEMD_VARIANTS};
use super::{ReportError, Results};

/// A written figure: `<stem>.png` and `<stem>.svg` in the output directory.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub stem: String,
    pub title: String,
    pub caption: String,
}

/// Seeds' curves on a common grid: the mean and the min-max band.
#[derive(Debug, Clone, PartialEq)]
pub struct Aggregate {
    pub xs: Vec<f64>,
    pub mean: Vec<f64>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    /// How many seeds each point averages (all of them: the grid is their common range).
    pub seeds: usize,
}

fn clean(series: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut s: Vec<(f64, f64)> =
        series.iter().copied().filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
    s.sort_by(|a, b| a.0.total_cmp(&b.0));
    // A repeated env-steps value keeps its last row.
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(s.len());
    for p in s {
        match out.last_mut() {
            Some(last) if last.0 == p.0 => *last = p,
            _ => out.push(p),
        }
    }
    out
}

fn interpolate(s: &[(f64, f64)], x: f64) -> f64 {
    let i = s.partition_point(|p| p.0 < x);
    match (i.checked_sub(1).map(|j| s[j]), s.get(i)) {
        (_, Some(b)) if b.0 == x => b.1,
        (Some(a), Some(b)) => a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0),
        (Some(a), None) => a.1,
        (None, Some(b)) => b.1,
        (None, None) => f64::NAN,
    }
}

/// Mean and min-max over seeds at every env-steps value any seed has within the range all seeds
/// cover (a seed without a row there is interpolated linearly). `None` for no points or no common
/// range.
pub fn aggregate(series: &[&[(f64, f64)]]) -> Option<Aggregate> {
    let series: Vec<Vec<(f64, f64)>> = series.iter().map(|s| clean(s)).filter(|s| !s.is_empty()).collect();
    let start = series.iter().map(|s| s[0].0).reduce(f64::max)?;
    let end = series.iter().map(|s| s[s.len() - 1].0).reduce(f64::min)?;
    if start > end {
        return None;
    }
    let mut xs: Vec<f64> =
        series.iter().flat_map(|s| s.iter().map(|p| p.0)).filter(|x| (start..=end).contains(x)).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    let mut agg =
        Aggregate { xs: Vec::new(), mean: Vec::new(), lo: Vec::new(), hi: Vec::new(), seeds: series.len() };
    for x in xs {
        let ys: Vec<f64> = series.iter().map(|s| interpolate(s, x)).collect();
        agg.mean.push(mean(&ys)?);
        agg.lo.push(ys.iter().copied().fold(f64::INFINITY, f64::min));
        agg.hi.push(ys.iter().copied().fold(f64::NEG_INFINITY, f64::max));
        agg.xs.push(x);
    }
    Some(agg)
}

/// A method's colour, the same in every figure (cemd1 red and cemd4 blue as in the paper's Fig. 3).
pub fn method_color(method: &str, methods: &[String]) -> RGBColor {
    const OTHERS: [RGBColor; 8] = [
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
        RGBColor(188, 189, 34),
        RGBColor(255, 187, 120),
        // Grey and black last: the expert's dashed line is dark grey.
        RGBColor(127, 127, 127),
        RGBColor(0, 0, 0),
    ];
    match method {
        "cemd1" => RGBColor(214, 39, 40),
        "cemd2" => RGBColor(255, 127, 14),
        "cemd3" => RGBColor(44, 160, 44),
        "cemd4" => RGBColor(31, 119, 180),
        other => {
            let i = methods.iter().filter(|m| !CEMD_VARIANTS.contains(&m.as_str())).position(|m| m == other);
            OTHERS[i.unwrap_or(0) % OTHERS.len()]
        }
    }
}

#[derive(Clone)]
struct Line {
    method: String,
    label: String,
    color: RGBColor,
    agg: Aggregate,
}

/// A horizontal reference line, dashed or dotted (`dotted`), in its colour.
#[derive(Debug, Clone, PartialEq)]
struct Reference {
    label: String,
    level: f64,
    dotted: bool,
    color: RGBColor,
}

/// The reference lines' dark grey (the expert's, the untrained actor's, a bound's 0).
const REFERENCE_GREY: RGBColor = RGBColor(64, 64, 64);

impl Reference {
    fn style(&self) -> (ShapeStyle, u32, u32) {
        let (on, off) = if self.dotted { (3, 5) } else { (10, 6) };
        (self.color.stroke_width(2), on, off)
    }
}

struct Panel {
    title: String,
    y_desc: String,
    lines: Vec<Line>,
    references: Vec<Reference>,
    /// The y range, where panels side by side share one; `None`: fitted to this panel's data.
    y_range: Option<(f64, f64)>,
}

/// The y range that holds every band and reference line, padded by 6%.
fn fitted_y_range(lines: &[Line], references: &[Reference]) -> (f64, f64) {
    let ys = lines.iter().flat_map(|l| l.agg.lo.iter().chain(&l.agg.hi).copied());
    let (lo, hi) = ys
        .chain(references.iter().map(|r| r.level))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| (lo.min(y), hi.max(y)));
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
    let pad = ((hi - lo) * 0.06).max(1e-6 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// Width of the legend column right of each chart (a legend inside the axes hid the curves' ends,
/// where the runs are compared): the longest label of any panel at about 8.5 px per character of
/// the 16 px font, after the 34 px key.
fn legend_width(panels: &[Panel]) -> u32 {
    let labels = panels
        .iter()
        .flat_map(|p| p.lines.iter().map(|l| &l.label).chain(p.references.iter().map(|r| &r.label)));
    let chars = labels.map(|l| l.chars().count()).max().unwrap_or(0) as u32;
    (34 + chars * 17 / 2 + 16).clamp(120, 360)
}

/// The legend, one entry per line and reference, top-aligned beside the chart's axes.
fn draw_legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, panel: &Panel) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let font = ("sans-serif", 16).into_font();
    let (x, mut y) = (6, 60);
    for l in &panel.lines {
        area.draw(&Rectangle::new([(x, y - 7), (x + 26, y + 7)], l.color.mix(0.18).filled())).map_err(err)?;
        area.draw(&PathElement::new(vec![(x, y), (x + 26, y)], l.color.stroke_width(3))).map_err(err)?;
        area.draw(&Text::new(l.label.clone(), (x + 34, y - 9), font.clone())).map_err(err)?;
        y += 26;
    }
    for r in &panel.references {
        let (style, on, off) = r.style();
        let (on, off) = (on as i32, off as i32);
        let mut start = x;
        while start < x + 26 {
            let end = (start + on).min(x + 26);
            area.draw(&PathElement::new(vec![(start, y), (end, y)], style)).map_err(err)?;
            start += on + off;
        }
        area.draw(&Text::new(r.label.clone(), (x + 34, y - 9), font.clone())).map_err(err)?;
        y += 26;
    }
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    legend_width: u32,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let x_max = panel.lines.iter().flat_map(|l| l.agg.xs.iter().copied()).fold(1.0, f64::max);
    let (y0, y1) = panel.y_range.unwrap_or_else(|| fitted_y_range(&panel.lines, &panel.references));
    let (area, legend) = area.split_horizontally(area.dim_in_pixel().0.saturating_sub(legend_width));
    draw_legend(&legend, panel)?;
    let mut chart = ChartBuilder::on(&area)
        .caption(&panel.title, ("sans-serif", 21))
        .margin(14)
        .x_label_area_size(52)
        .y_label_area_size(78)
        .build_cartesian_2d(0.0..x_max * 1.02, y0..y1)
        .map_err(err)?;
    let y_fmt = |y: &f64| format_value(*y, y1 - y0);
    chart
        .configure_mesh()
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&|x| format_steps(*x))
        .y_label_formatter(&y_fmt)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .x_desc("env steps")
        .y_desc(panel.y_desc.as_str())
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()
        .map_err(err)?;
    for l in &panel.lines {
        let band: Vec<(f64, f64)> = l
            .agg
            .xs
            .iter()
            .copied()
            .zip(l.agg.hi.iter().copied())
            .chain(l.agg.xs.iter().copied().zip(l.agg.lo.iter().copied()).rev())
            .collect();
        chart.draw_series(std::iter::once(Polygon::new(band, l.color.mix(0.18).filled()))).map_err(err)?;
    }
    for l in &panel.lines {
        let color = l.color;
        let points: Vec<(f64, f64)> = l.agg.xs.iter().copied().zip(l.agg.mean.iter().copied()).collect();
        if points.len() == 1 {
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, color.filled()))).map_err(err)?;
        } else {
            chart.draw_series(LineSeries::new(points, color.stroke_width(3))).map_err(err)?;
        }
    }
    for r in &panel.references {
        let (style, on, off) = r.style();
        let ends = vec![(0.0, r.level), (x_max * 1.02, r.level)];
        chart.draw_series(DashedLineSeries::new(ends, on, off, style)).map_err(err)?;
    }
    Ok(())
}

fn draw_all<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    panels: &[Panel],
    cols: usize,
    legend_width: u32,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(|e| e.to_string())?;
    let rows = panels.len().div_ceil(cols);
    let areas = root.split_evenly((rows, cols));
    for (area, panel) in areas.iter().zip(panels) {
        draw_panel(area, panel, legend_width)?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Writes `<out>/<stem>.png` and `.svg`: the panels in a grid of `cols` columns.
fn write_figure(
    out: &Path,
    stem: &str,
    title: &str,
    panels: &[Panel],
    cols: usize,
) -> Result<(), ReportError> {
    register_font();
    let cols = cols.min(panels.len()).max(1);
    let rows = panels.len().div_ceil(cols) as u32;
    // A lone panel gets more room.
    let (w, h) = if panels.len() == 1 { (960, 600) } else { (760, 500) };
    let legend = legend_width(panels);
    let w = w + legend;
    let size = (cols as u32 * w, rows * h + 40);
    let png = out.join(format!("{stem}.png"));
    let fail = |path: &Path| {
        let path = path.to_path_buf();
        move |reason| ReportError::Figure { path, reason }
    };
    draw_all(BitMapBackend::new(&png, size).into_drawing_area(), title, panels, cols, legend)
        .map_err(fail(&png))?;
    let svg = out.join(format!("{stem}.svg"));
    draw_all(SVGBackend::new(&svg, size).into_drawing_area(), title, panels, cols, legend).map_err(fail(&svg))
}

/// A file-name-safe form of a task name (`mjcf:robots/arm.xml` -> `mjcf_robots_arm.xml`).
pub fn slug(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect()
}

/// The aggregate of `column` over the finished runs of (task, method).
fn cell_curve(results: &Results, task: &str, method: &str, column: &str) -> Option<Aggregate> {
    let series: Vec<&[(f64, f64)]> = results
        .finished()
        .filter(|(_, s)| s.task == task && s.method == method)
        .map(|(r, _)| r.series(column))
        .collect();
    aggregate(&series)
}

/// A method's line against env steps; `None` where its runs log every row at one env-steps value
/// (BC: it trains on the demonstrations alone, so it has no curve against env steps).
fn line(results: &Results, methods: &[String], task: &str, method: &str, column: &str) -> Option<Line> {
    let agg = cell_curve(results, task, method, column).filter(|a| a.xs.len() >= 2)?;
    let seeds = if agg.seeds == 1 { "1 seed".to_string() } else { format!("{} seeds", agg.seeds) };
    let label = format!("{method} ({seeds})");
    Some(Line { method: method.to_string(), label, color: method_color(method, methods), agg })
}

/// A task's return reference lines: the mean `expert_return` of its finished runs (dashed), the
/// untrained actor's return (`tables::untrained_levels`, dotted) and BC-full's final return (dotted;
/// BC takes no env step, so it has no curve), where each exists.
fn return_references(results: &Results, task: &str) -> Vec<Reference> {
    let of_task = || results.finished().filter(move |(_, s)| s.task == task);
    let expert: Vec<f64> = of_task().filter_map(|(_, s)| s.expert_return).collect();
    let bc_full: Vec<f64> =
        of_task().filter(|(_, s)| s.method == "bc-full").filter_map(|(_, s)| s.final_return).collect();
    let untrained = untrained_levels(results).get(task).copied().flatten();
    let bc_color = method_color("bc-full", &results.methods());
    [
        (mean(&expert), "expert (demonstrations)", false, REFERENCE_GREY),
        (untrained, "untrained actor", true, REFERENCE_GREY),
        (mean(&bc_full), "bc-full (final)", true, bc_color),
    ]
    .into_iter()
    .filter_map(|(level, label, dotted, color)| {
        let level = level.filter(|v| v.is_finite())?;
        Some(Reference { label: label.to_string(), level, dotted, color })
    })
    .collect()
}

/// A task's learning-curve panels: the CEMD variants, and beside them (where any baseline has a
/// curve) CEMD-4 against the baselines, on one y range (a single panel held 7+ methods and hid
/// each one's end). Empty where no method has a curve.
fn curve_panels(results: &Results, methods: &[String], task: &str) -> Vec<Panel> {
    let lines: Vec<Line> =
        methods.iter().filter_map(|m| line(results, methods, task, m, "eval_return")).collect();
    if lines.is_empty() {
        return Vec::new();
    }
    let references = return_references(results, task);
    let y_range = Some(fitted_y_range(&lines, &references));
    let (variants, baselines): (Vec<Line>, Vec<Line>) =
        lines.into_iter().partition(|l| CEMD_VARIANTS.contains(&l.method.as_str()));
    let panel = |title: String, lines: Vec<Line>| Panel {
        title,
        y_desc: "return".into(),
        lines,
        references: references.clone(),
        y_range,
    };
    if baselines.is_empty() {
        return vec![panel(format!("{task}: evaluation return"), variants)];
    }
    let cemd4: Vec<Line> = variants.iter().filter(|l| l.method == "cemd4").cloned().collect();
    let mut panels = Vec::new();
    if !variants.is_empty() {
        panels.push(panel(format!("{task}: the CEMD variants"), variants));
    }
    panels.push(panel(format!("{task}: CEMD-4 and the baselines"), [cemd4, baselines].concat()));
    panels
}

/// Figure 2's columns: the CEMD variants among the methods, in their order.
fn bound_columns(methods: &[String]) -> Vec<&'static str> {
    CEMD_VARIANTS.iter().copied().filter(|v| methods.iter().any(|m| m == v)).collect()
}

/// Figure 2's panels: for each task with any curve of `eval_rg_minus_rub`, one panel per CEMD
/// variant (empty where that variant has no run), the row's panels on one y range.
fn bound_panels(results: &Results, methods: &[String], tasks: &[String]) -> Vec<Panel> {
    let columns = bound_columns(methods);
    let zero =
        Reference { label: "0 (bound is tight)".into(), level: 0.0, dotted: false, color: REFERENCE_GREY };
    let mut panels = Vec::new();
    for task in tasks {
        let lines: Vec<Option<Line>> =
            columns.iter().map(|v| line(results, methods, task, v, "eval_rg_minus_rub")).collect();
        let present: Vec<Line> = lines.iter().flatten().cloned().collect();
        if present.is_empty() {
            continue;
        }
        let y_range = Some(fitted_y_range(&present, std::slice::from_ref(&zero)));
        for (variant, line) in columns.iter().zip(lines) {
            panels.push(Panel {
                title: format!("{task}: {variant}"),
                y_desc: "r_g − r_gUB (mean per step)".into(),
                lines: line.into_iter().collect(),
                references: vec![zero.clone()],
                y_range,
            });
        }
    }
    panels
}

const BAND: &str = "mean over seeds, band = min-max over seeds";

/// Draws every figure into `out` and says what each shows.
pub fn write_all(results: &Results, out: &Path) -> Result<Vec<Figure>, ReportError> {
    let tasks = results.tasks();
    let methods = results.methods();
    let mut figures = Vec::new();

    // Learning curves, one file per task.
    for task in &tasks {
        let panels = curve_panels(results, &methods, task);
        if panels.is_empty() {
            continue;
        }
        let stem = format!("curves_{}", slug(task));
        write_figure(out, &stem, &format!("Learning curves on {task}; {BAND}"), &panels, 2)?;
        figures.push(Figure {
            stem,
            title: format!("Learning curves: {task}"),
            caption: format!(
                "Evaluation return (`eval_return`) against env steps on {task}: the CEMD variants (left) \
                 and CEMD-4 against the baselines (right, where any has run), on one y range; {BAND}. \
                 Dashed: the demonstrations' mean return; dotted: the untrained actor's return (grey; the \
                 runs' evaluations before they began to learn) and BC-full's final return (its colour). Methods that \
                 take no env step (BC) have no curve here: their final return is in Table 1."
            ),
        });
    }

    // Figure 2: r_g - r_gUB, a row per task and a panel per CEMD variant, one y range per row.
    let panels = bound_panels(results, &methods, &tasks);
    if !panels.is_empty() {
        let stem = "fig2_rg_minus_rub".to_string();
        let cols = bound_columns(&methods).len();
        write_figure(out, &stem, &format!("Figure 2: r_g − r_gUB during training; {BAND}"), &panels, cols)?;
        figures.push(Figure {
            stem,
            title: "Figure 2: greedy EMD reward minus its upper bound".into(),
            caption: format!(
                "`eval_rg_minus_rub`: the mean per-step difference between the greedy EMD reward r_g and \
                 its upper-bound reward r_gUB over the evaluation episodes, against env steps: a row per \
                 task, a panel per CEMD variant, the panels of a row on one y range; {BAND}. Negative: \
                 r_gUB is an upper bound. Every variant's reward server computes both; CEMD-2 and CEMD-4 \
                 train on the bound (`L_gUB`), CEMD-1 and CEMD-3 only log it."
            ),
        });
    }

    // Figure 3: return and BC error, cemd1 (unbounded) against cemd4 (bounded), a row per task.
    let mut panels = Vec::new();
    let pair = ["cemd1", "cemd4"];
    for task in &tasks {
        let lines = |col: &str| -> Vec<Line> {
            pair.iter().filter_map(|m| line(results, &methods, task, m, col)).collect()
        };
        let (returns, bc) = (lines("eval_return"), lines("bc_error"));
        if returns.is_empty() && bc.is_empty() {
            continue;
        }
        panels.push(Panel {
            title: format!("{task}: evaluation return"),
            y_desc: "return".into(),
            references: return_references(results, task),
            lines: returns,
            y_range: None,
        });
        panels.push(Panel {
            title: format!("{task}: BC error"),
            y_desc: "BC error (action MSE)".into(),
            lines: bc,
            references: Vec::new(),
            y_range: None,
        });
    }
    if !panels.is_empty() {
        let stem = "fig3_cemd1_vs_cemd4".to_string();
        write_figure(
            out,
            &stem,
            &format!("Figure 3: cemd1 (unbounded) vs cemd4 (bounded); {BAND}"),
            &panels,
            2,
        )?;
        figures.push(Figure {
            stem,
            title: "Figure 3: cemd1 against cemd4, return and BC error".into(),
            caption: format!(
                "Left: evaluation return; right: BC error (mean squared error between the policy's \
                 actions and the demonstrated ones on the demonstrations' states), against env steps, \
                 cemd1 (red, greedy EMD loss only) and cemd4 (blue, with the upper- and lower-bound \
                 losses), a row per task; {BAND}."
            ),
        });
    }
    Ok(figures)
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::super::{Run, Summary};
    use super::*;

    #[test]
    fn aggregate_takes_mean_and_min_max_over_the_common_range() {
        let a = [(0.0, 0.0), (10.0, 10.0), (20.0, 20.0), (30.0, 99.0)];
        let b = [(0.0, 2.0), (5.0, 4.0), (20.0, 10.0)];
        let agg = aggregate(&[&a, &b]).unwrap();
        assert_eq!(agg.seeds, 2);
        assert_eq!(agg.xs, [0.0, 5.0, 10.0, 20.0]);
        // b at 10 interpolates 4 + (10 - 4) * 5 / 15 = 6; a at 5 interpolates 5.
        assert_eq!(agg.mean, [1.0, 4.5, 8.0, 15.0]);
        assert_eq!(agg.lo, [0.0, 4.0, 6.0, 10.0]);
        assert_eq!(agg.hi, [2.0, 5.0, 10.0, 20.0]);
        assert_eq!(aggregate(&[&[], &[]]), None);
        assert_eq!(aggregate(&[&[(0.0, 1.0)], &[(5.0, 1.0)]]), None);
    }

    #[test]
    fn slugs_are_file_names() {
        assert_eq!(slug("mjcf:robots/arm.xml"), "mjcf_robots_arm.xml");
    }

    /// A finished hopper run of `method` whose `eval_return` is `points`.
    fn run(method: &str, points: &[(f64, f64)]) -> Run {
        let summary = Summary {
            task: "hopper".into(),
            method: method.into(),
            seed: 0,
            env_steps: Some(points[points.len() - 1].0 as u64),
            final_return: Some(1.0),
            final_return_std: Some(0.0),
            final_episodes: Some(40),
            final_emd: Some(1.0),
            expert_return: Some(2.0),
            train_wall_s: None,
            updates_per_s: None,
        };
        Run {
            task: "hopper".into(),
            method: method.into(),
            seed: Some(0),
            dir: PathBuf::from("r"),
            summary: Some(summary),
            metrics: [("eval_return".to_string(), points.to_vec())].into_iter().collect(),
            eval_return_by_updates: Vec::new(),
        }
    }

    fn results_of(runs: Vec<Run>) -> Results {
        Results { dir: PathBuf::from("r"), runs }
    }

    #[test]
    fn a_method_without_env_steps_has_no_curve_against_them() {
        // BC logs its evaluations every 5000 updates, all at env step 0.
        let results = results_of(vec![
            run("bc", &[(0.0, 0.0), (0.0, 1.0), (0.0, 2.0)]),
            run("cemd4", &[(5000.0, 0.0), (10000.0, 1.0), (15000.0, 2.0)]),
        ]);
        let methods = results.methods();
        assert!(line(&results, &methods, "hopper", "bc", "eval_return").is_none());
        let cemd4 = line(&results, &methods, "hopper", "cemd4", "eval_return").unwrap();
        assert_eq!(cemd4.agg.xs, [5000.0, 10000.0, 15000.0]);
    }

    #[test]
    fn learning_curves_put_the_baselines_beside_cemd4_on_one_y_range() {
        let results = results_of(vec![
            run("cemd1", &[(5000.0, 0.0), (10000.0, 100.0)]),
            run("cemd4", &[(5000.0, 10.0), (10000.0, 3000.0)]),
            run("sqil", &[(5000.0, -50.0), (10000.0, 20.0)]),
            run("bc", &[(0.0, 5.0), (0.0, 6.0)]),
        ]);
        let methods = results.methods();
        let panels = curve_panels(&results, &methods, "hopper");
        let names = |p: &Panel| p.lines.iter().map(|l| l.method.clone()).collect::<Vec<_>>();
        assert_eq!(panels.len(), 2);
        assert_eq!(names(&panels[0]), ["cemd1", "cemd4"]);
        assert_eq!(names(&panels[1]), ["cemd4", "sqil"]);
        // Every line's range, -50 to 3000 (the expert's 2.0 within it), padded by 6% of 3050.
        for p in &panels {
            let (lo, hi) = p.y_range.unwrap();
            assert!((lo - -233.0).abs() < 1e-9 && (hi - 3183.0).abs() < 1e-9, "{lo} {hi}");
            let levels: Vec<(&str, f64)> = p.references.iter().map(|r| (r.label.as_str(), r.level)).collect();
            assert_eq!(
                levels,
                [("expert (demonstrations)", 2.0)],
                "no run evaluated before an update, no bc-full"
            );
        }

        // Without baselines: one panel, the variants.
        let results = results_of(vec![
            run("cemd1", &[(5000.0, 0.0), (10000.0, 1.0)]),
            run("cemd4", &[(5000.0, 1.0), (10000.0, 2.0)]),
        ]);
        let panels = curve_panels(&results, &results.methods(), "hopper");
        assert_eq!(panels.len(), 1);
        assert_eq!(names(&panels[0]), ["cemd1", "cemd4"]);
        assert!(curve_panels(&results, &results.methods(), "walker2d").is_empty());
    }

    #[test]
    fn figure_2_has_a_panel_per_variant_and_one_y_range_per_task() {
        let bound = |method: &str, points: &[(f64, f64)]| {
            let mut r = run(method, &[(5000.0, 0.0), (10000.0, 1.0)]);
            r.metrics.insert("eval_rg_minus_rub".into(), points.to_vec());
            r
        };
        let results = results_of(vec![
            bound("cemd1", &[(5000.0, -0.01), (10000.0, -0.02)]),
            bound("cemd4", &[(5000.0, -0.5), (10000.0, -0.3)]),
            run("dac", &[(5000.0, 0.0), (10000.0, 1.0)]),
        ]);
        let methods = results.methods();
        let panels = bound_panels(&results, &methods, &["hopper".into(), "ant".into()]);
        let titles: Vec<&str> = panels.iter().map(|p| p.title.as_str()).collect();
        assert_eq!(titles, ["hopper: cemd1", "hopper: cemd4"], "no panel for ant, none for dac");
        for p in &panels {
            assert_eq!(p.lines.len(), 1);
            // -0.5 to 0 (the reference), padded by 6% of 0.5.
            let (lo, hi) = p.y_range.unwrap();
            assert!((lo - -0.53).abs() < 1e-12 && (hi - 0.03).abs() < 1e-12, "{lo} {hi}");
        }
    }

    #[test]
    fn return_panels_show_the_untrained_actor_and_bc_full_beside_the_expert() {
        // cemd1 evaluates 0.5 and 1.5 before it learns (untrained: 1.0), then learns.
        let mut cemd1 = run("cemd1", &[(5000.0, 0.5), (10000.0, 1.5), (15000.0, 9.0)]);
        cemd1.metrics.insert("updates".into(), vec![(5000.0, 0.0), (10000.0, 0.0), (15000.0, 5000.0)]);
        let mut bc_full = run("bc-full", &[(0.0, 1.0)]);
        bc_full.summary.as_mut().unwrap().final_return = Some(1.8);
        let results = results_of(vec![cemd1, bc_full]);
        let references = return_references(&results, "hopper");
        let got: Vec<(&str, f64, bool)> =
            references.iter().map(|r| (r.label.as_str(), r.level, r.dotted)).collect();
        assert_eq!(
            got,
            [
                ("expert (demonstrations)", 2.0, false),
                ("untrained actor", 1.0, true),
                ("bc-full (final)", 1.8, true)
            ]
        );
        // The figure draws with them (legend entries, dotted lines) without error.
        let dir = tempfile::tempdir().unwrap();
        let figures = write_all(&results, dir.path()).unwrap();
        assert!(
            figures.iter().any(|f| f.stem == "curves_hopper"),
            "{:?}",
            figures.iter().map(|f| &f.stem).collect::<Vec<_>>()
        );
    }
}
