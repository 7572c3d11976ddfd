//! The summary block of a results document (RESULTS.md's first screen), regenerated from the runs:
//! `cemd report DIR --summary-into FILE` replaces what stands between the two markers in FILE.
//!
//! ```text
//! <!-- cemd report summary: begin -->
//! | robot | cemd1 | ... |       one row per task, one column per method
//! <!-- cemd report summary: end -->
//! ```
//!
//! A cell is the floored score (D4RL's `(R - R_untrained) / (R_expert - R_untrained)`, mean ± std
//! over seeds, their number), and under it the plain ratio `R / R_expert` and the true EMD; the best
//! floored mean of a row is bold. Nothing in the block is typed by hand.

use std::fmt::Write;
use std::path::Path;

use super::tables::{Metric, Table};
use super::{io_err, ReportError};

pub const BEGIN: &str = "<!-- cemd report summary: begin -->";
pub const END: &str = "<!-- cemd report summary: end -->";

fn two(x: Option<f64>) -> String {
    x.map_or("—".into(), |v| format!("{v:.2}"))
}

/// An EMD: two decimals, none from 100 on (a flipped robot's runs reach thousands).
fn emd_text(x: Option<f64>) -> String {
    match x {
        Some(v) if v.abs() >= 100.0 => format!("{v:.0}"),
        other => two(other),
    }
}

/// The summary table of the report's tables (markdown, ending in a newline): the floored, ratio
/// and EMD tables of [`super::build_tables`], none of them rebuilt.
pub fn table(tables: &[Table]) -> String {
    let of =
        |metric| tables.iter().find(|t| t.metric == metric).expect("build_tables makes every metric's table");
    let (floored, ratio, emd) = (of(Metric::FlooredReturn), of(Metric::NormalizedReturn), of(Metric::Emd));
    let mut s = format!("| robot | {} |\n", floored.methods.join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(floored.methods.len()));
    for task in &floored.tasks {
        let cells: Vec<String> = floored
            .methods
            .iter()
            .map(|method| {
                let Some(f) = floored.cell(task, method).filter(|c| c.mean.is_some()) else {
                    return "—".into();
                };
                let std = f.std.map_or("-".into(), |s| format!("{s:.2}"));
                let mut head = format!("{} ± {std} ({})", two(f.mean), f.n());
                if f.bold {
                    head = format!("**{head}**");
                }
                let r = ratio.cell(task, method).and_then(|c| c.mean);
                let e = emd.cell(task, method).and_then(|c| c.mean);
                format!("{head}<br><sub>ratio {} · EMD {}</sub>", two(r), emd_text(e))
            })
            .collect();
        let _ = writeln!(s, "| {task} | {} |", cells.join(" | "));
    }
    s
}

/// `text` with the block between [`BEGIN`] and [`END`] replaced by `block`; `None` where the
/// markers are missing, repeated or out of order.
pub fn splice(text: &str, block: &str) -> Option<String> {
    let (b, e) = (text.find(BEGIN)?, text.find(END)?);
    if e < b || text.matches(BEGIN).count() != 1 || text.matches(END).count() != 1 {
        return None;
    }
    Some(format!("{}{BEGIN}\n{block}{}", &text[..b], &text[e..]))
}

/// Reads `path` and checks its markers, before any work is done.
pub fn read_checked(path: &Path) -> Result<String, ReportError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    splice(&text, "").ok_or_else(|| ReportError::Markers { path: path.to_path_buf() })?;
    Ok(text)
}

/// Rewrites the summary block of `path` (its checked `text`) from the report's `tables`.
pub fn write_into(path: &Path, text: &str, tables: &[Table]) -> Result<(), ReportError> {
    let new =
        splice(text, &table(tables)).ok_or_else(|| ReportError::Markers { path: path.to_path_buf() })?;
    std::fs::write(path, new).map_err(io_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{Results, Run, Summary};
    use std::path::PathBuf;

    /// A finished run whose first evaluation (env step 1000, no update yet) is the untrained floor.
    fn run(task: &str, method: &str, seed: i64, untrained: f64, final_return: f64, emd: f64) -> Run {
        let summary = Summary {
            task: task.into(),
            method: method.into(),
            seed,
            env_steps: Some(10_000),
            final_return: Some(final_return),
            final_return_std: Some(0.0),
            final_episodes: Some(10),
            final_emd: Some(emd),
            expert_return: Some(1000.0),
            train_wall_s: None,
            updates_per_s: None,
        };
        let metrics = [
            ("eval_return".to_string(), vec![(1000.0, untrained), (10_000.0, final_return)]),
            ("updates".to_string(), vec![(1000.0, 0.0), (10_000.0, 9000.0)]),
        ];
        Run {
            task: task.into(),
            method: method.into(),
            seed: Some(seed),
            dir: PathBuf::from("r"),
            summary: Some(summary),
            metrics: metrics.into_iter().collect(),
            eval_return_by_updates: Vec::new(),
        }
    }

    #[test]
    fn the_summary_floors_each_cell_at_the_untrained_return_and_keeps_the_ratio_and_emd_beside_it() {
        let results = Results {
            dir: PathBuf::from("r"),
            runs: vec![
                run("hopper", "cemd1", 0, 100.0, 550.0, 3.0),
                run("hopper", "cemd1", 1, 100.0, 730.0, 5.0),
                run("hopper", "dac", 0, 100.0, 280.0, 2936.84),
            ],
        };
        let md = table(&crate::report::build_tables(&results));
        // Floor 100 (every run's evaluation before its first update), expert 1000:
        // cemd1 (550 - 100) / 900 = 0.5 and (730 - 100) / 900 = 0.7: mean 0.60, std 0.141;
        // dac (280 - 100) / 900 = 0.20; ratios 0.64 and 0.28; EMD means 4.00 and 2937 (no decimals).
        let row = md.lines().find(|l| l.starts_with("| hopper")).unwrap();
        let cells: Vec<&str> = row.split(" | ").collect();
        assert_eq!(cells[1], "**0.60 ± 0.14 (2)**<br><sub>ratio 0.64 · EMD 4.00</sub>", "{md}");
        assert_eq!(cells[2].trim_end_matches(" |"), "0.20 ± - (1)<br><sub>ratio 0.28 · EMD 2937</sub>");
        assert!(md.starts_with("| robot | cemd1 | dac |\n|---|---|---|\n"), "{md}");
    }

    #[test]
    fn splicing_replaces_only_the_block_between_the_markers() {
        let text = format!("# Results\n\nintro\n{BEGIN}\nold table\n{END}\n\nrest\n");
        let new = splice(&text, "| new |\n").unwrap();
        assert_eq!(new, format!("# Results\n\nintro\n{BEGIN}\n| new |\n{END}\n\nrest\n"));
        assert_eq!(splice(&new, "| new |\n").unwrap(), new, "splicing again changes nothing");
        assert!(splice("no markers", "x").is_none());
        assert!(splice(&format!("{END}\n{BEGIN}\n"), "x").is_none(), "out of order");
        assert!(splice(&format!("{BEGIN}{BEGIN}{END}"), "x").is_none(), "repeated");
    }
}
