//! Table 1 (final return, raw and normalised), Table 2 (true EMD), and REPORT.md.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde_json::{json, Value};

use super::figures::Figure;
use super::stats::{mean, sample_std, welch_t_test, WelchResult};
use super::{Results, Summary};

/// The baseline every method is tested against (CEMD-1 = PWIL's reward).
pub const BASELINE: &str = "cemd1";
/// The CEMD variants, in the order their columns come first.
pub const CEMD_VARIANTS: [&str; 4] = ["cemd1", "cemd2", "cemd3", "cemd4"];
/// Significance level of the underline.
pub const ALPHA: f64 = 0.05;

/// cemd1..cemd4 first (those present), then the other methods alphabetically, each once.
pub fn order_methods<'a>(methods: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    let mut rest: Vec<String> = methods.into_iter().map(str::to_owned).collect();
    rest.sort();
    rest.dedup();
    let mut out: Vec<String> =
        CEMD_VARIANTS.iter().filter(|v| rest.iter().any(|m| m == *v)).map(|v| v.to_string()).collect();
    rest.retain(|m| !CEMD_VARIANTS.contains(&m.as_str()));
    out.extend(rest);
    out
}

/// What a table reports per run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// `final_return`.
    Return,
    /// `final_return` / the task's expert return (mean of its runs' `expert_return`).
    NormalizedReturn,
    /// D4RL's score: `(final_return - U) / (E - U)`, E the expert return as above and U the task's
    /// untrained return (mean of its runs' evaluations made before they began to learn), so 0 is
    /// doing what an untrained actor does and 1 the expert.
    FlooredReturn,
    /// `final_emd` (lower is better).
    Emd,
}

impl Metric {
    /// The `table` key of `--json`.
    pub fn key(self) -> &'static str {
        match self {
            Metric::Return => "return",
            Metric::NormalizedReturn => "normalized_return",
            Metric::FlooredReturn => "floored_return",
            Metric::Emd => "emd",
        }
    }

    pub fn higher_is_better(self) -> bool {
        !matches!(self, Metric::Emd)
    }

    fn better(self, a: f64, b: f64) -> bool {
        if self.higher_is_better() {
            a > b
        } else {
            a < b
        }
    }
}

/// One (task, method) cell: the statistics over seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub metric: Metric,
    pub task: String,
    pub method: String,
    /// One value per finished run (runs whose value is null are left out).
    pub values: Vec<f64>,
    pub mean: Option<f64>,
    /// Sample standard deviation (ddof 1); `None` for n < 2.
    pub std: Option<f64>,
    /// Welch's t-test of this cell against the task's cemd1 cell (`None` for cemd1 itself, or
    /// where undefined).
    pub vs_baseline: Option<WelchResult>,
    /// The exact rank-sum test of this cell against cemd1's (`stats::exact_rank_sum_p`): what a
    /// handful of seeds allows without assuming normal returns.
    pub rank_p: Option<f64>,
    /// The best mean of the task's row (ties all bold).
    pub bold: bool,
    /// Better mean than cemd1's, with Welch's two-sided p < 0.05.
    pub underline: bool,
}

impl Cell {
    pub fn n(&self) -> usize {
        self.values.len()
    }

    pub fn p_vs_baseline(&self) -> Option<f64> {
        self.vs_baseline.map(|w| w.p)
    }

    /// `{"table", "task", "method", "n", "mean", "std", "p_vs_cemd1", "rank_p_vs_cemd1", "bold",
    /// "underline"}`, null
    /// where undefined.
    pub fn to_json(&self) -> Value {
        json!({
            "table": self.metric.key(),
            "task": self.task,
            "method": self.method,
            "n": self.n(),
            "mean": self.mean,
            "std": self.std,
            "p_vs_cemd1": self.p_vs_baseline(),
            "rank_p_vs_cemd1": self.rank_p,
            "bold": self.bold,
            "underline": self.underline,
        })
    }
}

/// A table: rows = tasks, columns = methods.
#[derive(Debug, Clone)]
pub struct Table {
    pub metric: Metric,
    pub tasks: Vec<String>,
    pub methods: Vec<String>,
    /// Task-major: `cells[t * methods.len() + m]`.
    pub cells: Vec<Cell>,
    /// The expert return each task's values are divided by (normalised tables only).
    pub expert: BTreeMap<String, Option<f64>>,
    /// Each task's untrained return (the floored table's floor).
    pub untrained: BTreeMap<String, Option<f64>>,
}

/// The expert level of each task: the mean `expert_return` of its finished runs, `None` where no
/// run has one or it is not positive (a ratio to a non-positive return is no score).
pub fn expert_levels(results: &Results) -> BTreeMap<String, Option<f64>> {
    results
        .tasks()
        .into_iter()
        .map(|task| {
            let xs: Vec<f64> = results
                .finished()
                .filter(|(_, s)| s.task == task)
                .filter_map(|(_, s)| s.expert_return.filter(|v| v.is_finite()))
                .collect();
            let level = mean(&xs).filter(|v| *v > 0.0);
            (task, level)
        })
        .collect()
}

/// The untrained return of each task: the mean over its runs (finished or not) of each run's
/// untrained evaluation ([`super::Run::untrained_return`]); `None` where no run has one (BC makes
/// its first evaluation after updates).
pub fn untrained_levels(results: &Results) -> BTreeMap<String, Option<f64>> {
    results
        .tasks()
        .into_iter()
        .map(|task| {
            let xs: Vec<f64> =
                results.runs.iter().filter(|r| r.task == task).filter_map(|r| r.untrained_return()).collect();
            (task, mean(&xs))
        })
        .collect()
}

impl Table {
    pub fn build(metric: Metric, results: &Results) -> Table {
        let tasks = results.tasks();
        let methods = results.methods();
        let expert = expert_levels(results);
        let untrained = untrained_levels(results);
        let level = |levels: &BTreeMap<String, Option<f64>>, task: &str| levels.get(task).copied().flatten();
        let value = |s: &Summary| -> Option<f64> {
            let v = match metric {
                Metric::Return => s.final_return,
                Metric::NormalizedReturn => Some(s.final_return? / level(&expert, &s.task)?),
                Metric::FlooredReturn => {
                    let (e, u) = (level(&expert, &s.task)?, level(&untrained, &s.task)?);
                    (e > u).then_some((s.final_return? - u) / (e - u))
                }
                Metric::Emd => s.final_emd,
            }?;
            v.is_finite().then_some(v)
        };
        let mut cells = Vec::with_capacity(tasks.len() * methods.len());
        for task in &tasks {
            let row_start = cells.len();
            for method in &methods {
                let values: Vec<f64> = results
                    .finished()
                    .filter(|(_, s)| &s.task == task && &s.method == method)
                    .filter_map(|(_, s)| value(s))
                    .collect();
                cells.push(Cell {
                    metric,
                    task: task.clone(),
                    method: method.clone(),
                    mean: mean(&values),
                    std: sample_std(&values),
                    values,
                    vs_baseline: None,
                    rank_p: None,
                    bold: false,
                    underline: false,
                });
            }
            let row = &mut cells[row_start..];
            let baseline = row.iter().find(|c| c.method == BASELINE).map(|c| (c.values.clone(), c.mean));
            let best =
                row.iter().filter_map(|c| c.mean).reduce(|a, b| if metric.better(b, a) { b } else { a });
            for c in row.iter_mut() {
                c.bold = c.mean.is_some() && c.mean == best;
                if let Some((base, base_mean)) = &baseline {
                    if c.method != BASELINE {
                        c.vs_baseline = welch_t_test(&c.values, base);
                        c.rank_p = super::stats::exact_rank_sum_p(&c.values, base);
                        c.underline = matches!((c.vs_baseline, c.mean, base_mean),
                            (Some(w), Some(m), Some(b)) if w.p < ALPHA && metric.better(m, *b));
                    }
                }
            }
        }
        Table { metric, tasks, methods, cells, expert, untrained }
    }

    pub fn cell(&self, task: &str, method: &str) -> Option<&Cell> {
        let t = self.tasks.iter().position(|x| x == task)?;
        let m = self.methods.iter().position(|x| x == method)?;
        self.cells.get(t * self.methods.len() + m)
    }

    fn row(&self, t: usize) -> &[Cell] {
        &self.cells[t * self.methods.len()..(t + 1) * self.methods.len()]
    }

    /// Decimals for a row (3 for ratios, else [`row_decimals`] of its means).
    fn decimals(&self, t: usize) -> usize {
        if self.metric == Metric::NormalizedReturn {
            return 3;
        }
        let means: Vec<f64> = self.row(t).iter().filter_map(|c| c.mean).collect();
        row_decimals(&means)
    }

    /// The markdown table of `mean ± std (n)` cells, bold and underlined.
    pub fn markdown(&self) -> String {
        let mut s = header(&self.methods);
        for (t, task) in self.tasks.iter().enumerate() {
            let d = self.decimals(t);
            let cells: Vec<String> = self.row(t).iter().map(|c| format_cell(c, d)).collect();
            let _ = writeln!(s, "| {task} | {} |", cells.join(" | "));
        }
        s
    }

    /// The markdown table of p-values against cemd1 (columns: the other methods).
    pub fn p_value_markdown(&self) -> String {
        let others: Vec<String> = self.methods.iter().filter(|m| *m != BASELINE).cloned().collect();
        let mut s = header(&others);
        for (t, task) in self.tasks.iter().enumerate() {
            let base_n = self.row(t).iter().find(|c| c.method == BASELINE).map_or(0, Cell::n);
            let cells: Vec<String> = self
                .row(t)
                .iter()
                .filter(|c| c.method != BASELINE)
                .map(|c| match c.vs_baseline {
                    Some(w) => format!(
                        "{} (t = {:.2}, df = {:.1}; rank-sum {})",
                        format_p(w.p),
                        w.t,
                        w.df,
                        c.rank_p.map_or("n/a".into(), format_p)
                    ),
                    None if c.n() == 0 || base_n == 0 => "—".into(),
                    None => "n/a".into(),
                })
                .collect();
            let _ = writeln!(s, "| {task} | {} |", cells.join(" | "));
        }
        let tests = self.cells.iter().filter(|c| c.vs_baseline.is_some()).count();
        let _ = writeln!(
            s,
            "\n{tests} comparisons in this table, each at 0.05: about {:.1} would come out significant by chance alone.",
            tests as f64 * 0.05
        );
        s
    }
}

fn header(columns: &[String]) -> String {
    let mut s = format!("| task | {} |\n|---|", columns.join(" | "));
    s.push_str(&"---:|".repeat(columns.len()));
    s.push('\n');
    s
}

/// One row's decimals: about four significant digits of the median magnitude of its means. The
/// median, not the largest: one outlier cell (a flipped robot's EMD of 2937 beside 2-12) must not
/// round the whole row to integers.
fn row_decimals(means: &[f64]) -> usize {
    let mut magnitudes: Vec<f64> = means.iter().map(|m| m.abs()).filter(|m| m.is_finite()).collect();
    magnitudes.sort_by(f64::total_cmp);
    let Some(&median) = magnitudes.get(magnitudes.len() / 2) else { return 3 };
    if median == 0.0 {
        return 3;
    }
    (3 - median.log10().floor() as i64).clamp(0, 4) as usize
}

/// `mean ± std (n)` (std `-` for one seed, `—` for no runs), `**bold**` and `<u>underlined</u>`.
pub fn format_cell(c: &Cell, decimals: usize) -> String {
    let Some(m) = c.mean else { return "—".into() };
    let std = c.std.map_or("-".into(), |s| format!("{s:.decimals$}"));
    let mut text = format!("{m:.decimals$} ± {std} ({})", c.n());
    if c.underline {
        text = format!("<u>{text}</u>");
    }
    if c.bold {
        text = format!("**{text}**");
    }
    text
}

/// A p-value: three decimals, or two significant digits below 0.001.
pub fn format_p(p: f64) -> String {
    if p < 1e-3 {
        format!("{p:.1e}")
    } else {
        format!("{p:.3}")
    }
}

/// `task level` per task, `task none (why)` where it has none.
fn levels_text(levels: &BTreeMap<String, Option<f64>>, why_none: &str) -> String {
    let each = levels.iter().map(|(t, v)| match v {
        Some(v) => format!("{t} {v:.1}"),
        None => format!("{t} none ({why_none})"),
    });
    each.collect::<Vec<_>>().join(", ")
}

fn steps_or_dash(x: Option<f64>) -> String {
    x.map_or("—".into(), cemd_learner::plots::format_steps)
}

/// The whole REPORT.md.
pub fn render_report(results: &Results, tables: &[Table], figures: &[Figure]) -> String {
    let finished = results.finished().count();
    let unfinished: Vec<_> = results.unfinished().collect();
    let tasks = results.tasks();
    let methods = results.methods();
    let mut s = String::new();
    let _ = writeln!(s, "# Results of `{}`\n", results.dir.display());
    let _ = writeln!(
        s,
        "{finished} finished and {} unfinished runs: {} task(s) × {} method(s). Written by `cemd report`.\n",
        unfinished.len(),
        tasks.len(),
        methods.len()
    );
    s.push_str(
        "**Final return** (Table 1) is `final_return` of each run's `summary.json`: the mean return of \
         the run's final policy over its final evaluation's episodes (not the best evaluation during \
         training). **True EMD** (Table 2) is `final_emd`, the same final policy's mean exact EMD to the \
         demonstrations. A cell is `mean ± sample std (n seeds)` over the finished runs (std `-` for a \
         single seed, `—` for no run with a value). **Bold**: the best mean of the task (highest return, \
         lowest EMD). <u>Underlined</u>: better mean than cemd1 with Welch's two-sided t-test \
         (unequal variances) p < 0.05; p-values below each table. Unfinished runs (no `summary.json`) \
         are left out of the tables and the figures.\n\n",
    );
    for table in tables {
        match table.metric {
            Metric::Return => {
                s.push_str("## Table 1: final return\n\n");
                s.push_str(&table.markdown());
                s.push_str("\np-values against cemd1: Welch's t-test, two-sided (`n/a`: fewer than 2 seeds on a side, or both sides without variance), with the exact rank-sum test beside it (3 against 5 seeds cannot go below 0.036, 3 against 3 below 0.1):\n\n");
                s.push_str(&table.p_value_markdown());
            }
            Metric::NormalizedReturn => {
                s.push_str("\n### Table 1b: normalised return (final return / expert return)\n\n");
                s.push_str("The expert return of a task is the mean `expert_return` (the demonstrations' mean return) over its finished runs: ");
                let _ = writeln!(
                    s,
                    "{}. Its p-values are those of Table 1 (the same runs, scaled per task).\n",
                    levels_text(&table.expert, "no positive expert_return")
                );
                s.push_str(&table.markdown());
            }
            Metric::FlooredReturn => {
                s.push_str("\n### Table 1c: normalised with a floor, (R - R_untrained) / (R_expert - R_untrained)\n\n");
                s.push_str(
                    "D4RL's score: 0 is what the untrained actor does, 1 the expert, below 0 worse than \
                            doing nothing. R_untrained of a task is the mean over its runs of each run's \
                            evaluations before it began to learn (the initial actor, during TD3's start \
                            steps: fewer than one update per 100 env steps): ",
                );
                let _ = writeln!(
                    s,
                    "{}. Its p-values are those of Table 1.\n",
                    levels_text(&table.untrained, "no run evaluated before it began to learn")
                );
                s.push_str(&table.markdown());
            }
            Metric::Emd => {
                s.push_str("\n## Table 2: true EMD to the demonstrations (lower is better)\n\n");
                s.push_str(&table.markdown());
                s.push_str("\np-values against cemd1:\n\n");
                s.push_str(&table.p_value_markdown());
            }
        }
    }
    s.push_str("\n## Runs per cell\n\nFinished runs (+ unfinished):\n\n");
    s.push_str(&header(&methods));
    for task in &tasks {
        let cells: Vec<String> = methods
            .iter()
            .map(|m| {
                let of = |done: bool| {
                    results
                        .runs
                        .iter()
                        .filter(|r| &r.task == task && &r.method == m && r.summary.is_some() == done)
                        .count()
                };
                match of(false) {
                    0 => of(true).to_string(),
                    u => format!("{} + {u}", of(true)),
                }
            })
            .collect();
        let _ = writeln!(s, "| {task} | {} |", cells.join(" | "));
    }
    s.push_str("\n## Unfinished runs\n\n");
    if unfinished.is_empty() {
        s.push_str("None.\n");
    }
    for r in &unfinished {
        let evals = r.series("eval_return");
        let rel = r.dir.strip_prefix(&results.dir).unwrap_or(&r.dir);
        let _ = writeln!(
            s,
            "- `{}`: no summary.json; metrics.csv has {} evaluation(s), the last at {} env steps",
            rel.display(),
            evals.len(),
            steps_or_dash(evals.last().map(|p| p.0))
        );
    }
    s.push_str("\n## Figures\n\n");
    s.push_str(
        "Each curve is the mean over a cell's finished seeds at the env steps all of them reached \
         (seeds evaluated at different steps are interpolated linearly); the shaded band spans the \
         seeds' minimum to maximum. Every figure is also written as SVG beside its PNG.\n\n",
    );
    if figures.is_empty() {
        s.push_str("No figure: no finished run has evaluation rows in its metrics.csv.\n");
    }
    for f in figures {
        let _ = writeln!(
            s,
            "### {}\n\n![{}]({}.png)\n\n{} ([SVG]({}.svg))\n",
            f.title, f.title, f.stem, f.caption, f.stem
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::super::{build_tables, cells_json, collect, run, ReportArgs, ReportError};
    use super::*;

    fn write_run(
        root: &Path,
        task: &str,
        method: &str,
        seed: i64,
        ret: f64,
        emd: Option<f64>,
        expert: Option<f64>,
    ) {
        let dir = root.join(task).join(method).join(format!("seed{seed}"));
        std::fs::create_dir_all(&dir).unwrap();
        let summary = json!({
            "task": task, "method": method, "seed": seed, "env_steps": 20000,
            "final_return": ret, "final_return_std": 1.0, "final_episodes": 10,
            "final_emd": emd, "expert_return": expert, "something_else": [1, 2],
        });
        std::fs::write(dir.join("summary.json"), summary.to_string()).unwrap();
        let mut csv = String::from(
            "env_steps,updates,eval_return,eval_return_std,eval_emd,eval_rg_minus_rub,bc_error\n",
        );
        for i in 0..=4 {
            let x = i as f64 * 5000.0;
            let f = x / 20000.0;
            let _ =
                writeln!(csv, "{x},{},{},1,{},{},{}", i * 100, ret * f, 10.0 - f, -1.0 + f, 0.5 - 0.1 * f);
            // a training row without evaluation
            let _ = writeln!(csv, "{},{},,,,,{}", x + 2500.0, i * 100 + 50, 0.45 - 0.1 * f);
        }
        std::fs::write(dir.join("metrics.csv"), csv).unwrap();
    }

    /// hopper: cemd1 100/110/120 (EMD 5/6/7), cemd4 200/210/220 (EMD 3/3.5/4), td3 50 (EMD
    /// null), expert 400; one unfinished cemd4 run. walker: cemd1 300/310 (EMD 2/2), cemd2 305/315
    /// (EMD 1/1), no expert return.
    fn synthetic(root: &Path) {
        for (seed, (r, e)) in [(100.0, 5.0), (110.0, 6.0), (120.0, 7.0)].into_iter().enumerate() {
            write_run(root, "hopper", "cemd1", seed as i64, r, Some(e), Some(400.0));
        }
        for (seed, (r, e)) in [(200.0, 3.0), (210.0, 3.5), (220.0, 4.0)].into_iter().enumerate() {
            write_run(root, "hopper", "cemd4", seed as i64, r, Some(e), Some(400.0));
        }
        write_run(root, "hopper", "td3", 0, 50.0, None, Some(400.0));
        let unfinished = root.join("hopper/cemd4/seed3");
        std::fs::create_dir_all(&unfinished).unwrap();
        std::fs::write(unfinished.join("metrics.csv"), "env_steps,eval_return\n5000,20\n10000,\n").unwrap();
        for (seed, r) in [300.0, 310.0].into_iter().enumerate() {
            write_run(root, "walker", "cemd1", seed as i64, r, Some(2.0), None);
        }
        for (seed, r) in [305.0, 315.0].into_iter().enumerate() {
            write_run(root, "walker", "cemd2", seed as i64, r, Some(1.0), None);
        }
        std::fs::write(root.join("plan.toml"), "ignored = true\n").unwrap();
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9 * b.abs().max(1.0)
    }

    #[test]
    fn the_floor_is_the_runs_evaluations_before_their_first_update() {
        let run = |method: &str, ret: f64, evals: &[(f64, f64, f64)]| super::super::Run {
            task: "hc".into(),
            method: method.into(),
            seed: Some(0),
            dir: Default::default(),
            summary: Some(Summary {
                task: "hc".into(),
                method: method.into(),
                seed: 0,
                env_steps: Some(20_000),
                final_return: Some(ret),
                final_return_std: Some(1.0),
                final_episodes: Some(40),
                final_emd: Some(1.0),
                expert_return: Some(430.0),
                train_wall_s: None,
                updates_per_s: None,
            }),
            metrics: [
                ("updates".to_string(), evals.iter().map(|&(x, u, _)| (x, u)).collect()),
                ("eval_return".to_string(), evals.iter().map(|&(x, _, r)| (x, r)).collect()),
            ]
            .into_iter()
            .collect(),
            eval_return_by_updates: Vec::new(),
        };
        // cemd1: untrained at 5k and 10k (10, 30: mean 20), learning from 15k; cemd4: 40 at 5k.
        // cemd1 logs 2 updates at 10k, as halfcheetah's start steps do: still the untrained actor.
        let a = run("cemd1", 230.0, &[(5000.0, 0.0, 10.0), (10000.0, 2.0, 30.0), (15000.0, 5000.0, 500.0)]);
        let b = run("cemd4", 30.0, &[(5000.0, 0.0, 40.0), (10000.0, 5000.0, 60.0)]);
        assert_eq!((a.untrained_return(), b.untrained_return()), (Some(20.0), Some(40.0)));
        let results = Results { dir: "r".into(), runs: vec![a, b] };
        let floored = Table::build(Metric::FlooredReturn, &results);
        // U = 30, E = 430: (230 - 30) / 400 and (30 - 30) / 400.
        assert_eq!(floored.untrained["hc"], Some(30.0));
        assert!(close(floored.cell("hc", "cemd1").unwrap().mean.unwrap(), 0.5));
        assert!(close(floored.cell("hc", "cemd4").unwrap().mean.unwrap(), 0.0));
        // The plain ratio keeps reading doing nothing as 30 / 430.
        let plain = Table::build(Metric::NormalizedReturn, &results);
        assert!(close(plain.cell("hc", "cemd4").unwrap().mean.unwrap(), 30.0 / 430.0));
    }

    #[test]
    fn a_row_keeps_four_significant_digits_of_its_median_cell_despite_an_outlier() {
        // Halfcheetah's true EMDs with BC's flipped seeds: median 9.47, so 3 decimals (not 0).
        assert_eq!(row_decimals(&[7.28, 9.64, 6.27, 9.47, 12.4, 2937.0, 9.2]), 3);
        // Returns of a few thousand with one near 0: integers.
        assert_eq!(row_decimals(&[2126.0, 1768.0, -7.3, 2347.0, 752.0]), 0);
        assert_eq!(row_decimals(&[36.6, 16.2, 3.57]), 2);
        assert_eq!(row_decimals(&[0.0004, 0.0002]), 4);
        assert_eq!(row_decimals(&[]), 3);
        assert_eq!(row_decimals(&[0.0, 0.0]), 3);
    }

    #[test]
    fn methods_order_cemd_variants_first_then_alphabetical() {
        let got = order_methods(["td3", "sqil", "cemd4", "bc", "cemd1", "dac", "cemd4", "cemd10"]);
        assert_eq!(got, ["cemd1", "cemd4", "bc", "cemd10", "dac", "sqil", "td3"]);
    }

    #[test]
    fn report_tables_bold_the_best_and_underline_significant_wins_over_cemd1() {
        let dir = tempfile::tempdir().unwrap();
        synthetic(dir.path());
        let results = collect(dir.path()).unwrap();
        assert_eq!(results.finished().count(), 11);
        assert_eq!(results.unfinished().count(), 1);
        assert_eq!(results.methods(), ["cemd1", "cemd2", "cemd4", "td3"]);
        let tables = build_tables(&results);
        let (ret, norm, emd) = (&tables[0], &tables[1], &tables[3]);

        let c1 = ret.cell("hopper", "cemd1").unwrap();
        assert_eq!((c1.n(), c1.mean, c1.std), (3, Some(110.0), Some(10.0)));
        assert!(!c1.bold && !c1.underline && c1.vs_baseline.is_none());
        let c4 = ret.cell("hopper", "cemd4").unwrap();
        assert_eq!((c4.n(), c4.mean, c4.std), (3, Some(210.0), Some(10.0)));
        // scipy 1.17.1: ttest_ind([200,210,220], [100,110,120], equal_var=False)
        let w = c4.vs_baseline.unwrap();
        assert!(close(w.t, 12.24744871391589) && close(w.p, 0.0002552167494419268), "{w:?}");
        assert!(c4.bold && c4.underline);
        // Fully separated 3 against 3: 2 of the 20 splits (scipy's mannwhitneyu, exact: 0.1).
        assert_eq!(c4.rank_p, Some(0.1));
        assert!(
            ret.p_value_markdown().contains("0.000 (t = 12.25, df = 4.0; rank-sum 0.100)")
                || ret.p_value_markdown().contains("2.6e-4 (t = 12.25, df = 4.0; rank-sum 0.100)"),
            "{}",
            ret.p_value_markdown()
        );
        let td3 = ret.cell("hopper", "td3").unwrap();
        assert_eq!((td3.n(), td3.mean, td3.std, td3.vs_baseline), (1, Some(50.0), None, None));
        assert!(!td3.bold && !td3.underline);
        assert_eq!(ret.cell("hopper", "cemd2").unwrap().n(), 0);
        assert_eq!(format_cell(td3, 1), "50.0 ± - (1)");
        assert_eq!(format_cell(c4, 1), "**<u>210.0 ± 10.0 (3)</u>**");

        // walker: cemd2 is higher but not significantly (p = 0.553): bold, not underlined.
        let w2 = ret.cell("walker", "cemd2").unwrap();
        assert!(w2.bold && !w2.underline && close(w2.p_vs_baseline().unwrap(), 0.5527864045000421));
        assert!(!ret.cell("walker", "cemd1").unwrap().bold);

        // Normalised by hopper's expert return 400; walker has none.
        let n1 = norm.cell("hopper", "cemd1").unwrap();
        assert!(close(n1.mean.unwrap(), 0.275) && close(n1.std.unwrap(), 0.025));
        assert!(norm.cell("hopper", "cemd4").unwrap().underline);
        assert_eq!(norm.expert["walker"], None);
        assert_eq!(
            (norm.cell("walker", "cemd1").unwrap().n(), norm.cell("walker", "cemd1").unwrap().mean),
            (0, None)
        );

        // EMD: lower is better.
        let e4 = emd.cell("hopper", "cemd4").unwrap();
        assert_eq!((e4.mean, e4.std), (Some(3.5), Some(0.5)));
        // scipy 1.17.1: ttest_ind([3,3.5,4], [5,6,7], equal_var=False)
        assert!(close(e4.p_vs_baseline().unwrap(), 0.031562231625678505));
        assert!(e4.bold && e4.underline);
        assert!(!emd.cell("hopper", "cemd1").unwrap().bold);
        assert_eq!(emd.cell("hopper", "td3").unwrap().n(), 0);
        // walker EMD: cemd2 lower, but both sides constant: no test, bold only.
        let we = emd.cell("walker", "cemd2").unwrap();
        assert!(we.bold && !we.underline && we.vs_baseline.is_none());

        let json = cells_json(&tables);
        let arr = json.as_array().unwrap();
        assert_eq!(arr.len(), 4 * 2 * 4);
        let td3_json = arr.iter().find(|c| c["table"] == "return" && c["method"] == "td3").unwrap();
        assert_eq!(td3_json["std"], Value::Null);
        assert_eq!(td3_json["p_vs_cemd1"], Value::Null);
        assert_eq!(td3_json["n"], 1);
    }

    #[test]
    fn report_run_writes_markdown_and_every_figure() {
        let dir = tempfile::tempdir().unwrap();
        synthetic(dir.path());
        let out = dir.path().join("out");
        let results_md = dir.path().join("RESULTS.md");
        let markers =
            format!("# R\n{}\nstale\n{}\ntail\n", super::super::summary::BEGIN, super::super::summary::END);
        std::fs::write(&results_md, &markers).unwrap();
        run(&ReportArgs {
            dir: dir.path().to_path_buf(),
            out: Some(out.clone()),
            json: false,
            controls: Vec::new(),
            summary_into: Some(results_md.clone()),
        })
        .unwrap();
        let summary = std::fs::read_to_string(&results_md).unwrap();
        assert!(summary.starts_with("# R\n") && summary.ends_with("\ntail\n"), "{summary}");
        assert!(!summary.contains("stale") && summary.contains("| hopper | "), "{summary}");
        // A file without the markers is refused before any work, and left as it was.
        std::fs::write(&results_md, "no markers\n").unwrap();
        let elsewhere = dir.path().join("elsewhere");
        let args = ReportArgs {
            dir: dir.path().to_path_buf(),
            out: Some(elsewhere.clone()),
            json: false,
            controls: Vec::new(),
            summary_into: Some(results_md.clone()),
        };
        let e = format!("{:#}", run(&args).unwrap_err());
        assert!(e.contains("summary: begin"), "{e}");
        assert_eq!(std::fs::read_to_string(&results_md).unwrap(), "no markers\n");
        assert!(!elsewhere.exists(), "no report was written");
        let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
        assert!(
            md.contains("| hopper | 110.0 ± 10.0 (3) | — | **<u>210.0 ± 10.0 (3)</u>** | 50.0 ± - (1) |"),
            "{md}"
        );
        assert!(md.contains("`hopper/cemd4/seed3`: no summary.json; metrics.csv has 1 evaluation(s), the last at 5k env steps"), "{md}");
        assert!(md.contains("| hopper | 3 | 0 | 3 + 1 | 1 |"), "{md}");
        assert!(md.contains("`final_return`"));
        for stem in ["curves_hopper", "curves_walker", "fig2_rg_minus_rub", "fig3_cemd1_vs_cemd4"] {
            for ext in ["png", "svg"] {
                let f = out.join(format!("{stem}.{ext}"));
                assert!(
                    std::fs::metadata(&f).map(|m| m.len() > 1000).unwrap_or(false),
                    "{} missing",
                    f.display()
                );
            }
            assert!(md.contains(&format!("({stem}.png)")), "{stem} not in REPORT.md");
        }
    }

    #[test]
    fn report_refuses_bad_summaries_and_empty_dirs_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nothing-here");
        let err = collect(&missing).unwrap_err().to_string();
        assert!(err.contains("nothing-here") && err.contains("no such results directory"), "{err}");
        let err = collect(dir.path()).unwrap_err();
        assert!(matches!(err, ReportError::NoRuns { .. }));
        assert!(err.to_string().contains(&dir.path().display().to_string()), "{err}");

        let run_dir = dir.path().join("hopper/cemd1/seed0");
        std::fs::create_dir_all(&run_dir).unwrap();
        let path = run_dir.join("summary.json");
        std::fs::write(&path, "{not json").unwrap();
        let err = collect(dir.path()).unwrap_err();
        assert!(
            matches!(err, ReportError::Summary { .. }) && err.to_string().contains("summary.json"),
            "{err}"
        );

        std::fs::write(&path, r#"{"task": "hopper", "method": "cemd1", "seed": 0, "env_steps": 10}"#)
            .unwrap();
        let err = collect(dir.path()).unwrap_err().to_string();
        assert!(err.contains(&path.display().to_string()) && err.contains("final_return"), "{err}");

        let mut full = json!({"task": "hopper", "method": "cemd1", "seed": 0, "env_steps": 10,
            "final_return": "high", "final_return_std": null, "final_episodes": 5, "final_emd": null,
            "expert_return": null});
        std::fs::write(&path, full.to_string()).unwrap();
        let err = collect(dir.path()).unwrap_err().to_string();
        assert!(err.contains("`final_return` must be a number"), "{err}");

        full["final_return"] = json!(12.5);
        std::fs::write(&path, full.to_string()).unwrap();
        let results = collect(dir.path()).unwrap();
        assert_eq!(results.runs[0].summary.as_ref().unwrap().final_return, Some(12.5));
    }
}
