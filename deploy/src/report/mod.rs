//! `cemd report DIR`: the tables and figures of a sweep's results.
//!
//! Reads the results directory that `cemd sweep` writes,
//!
//! ```text
//! DIR/<task>/<method>/seed<k>/summary.json   one finished run (a run dir without it is unfinished)
//! DIR/<task>/<method>/seed<k>/metrics.csv    its evaluation rows (read by header name)
//! ```
//!
//! and writes `OUT/REPORT.md` (Table 1: final return, raw and normalised by the expert's return;
//! Table 2: true EMD; Welch's t-test of every method against cemd1; runs per cell; unfinished
//! runs) with PNG and SVG figures beside it (learning curves per task, Figure 2: `r_g - r_gUB` per
//! CEMD variant, Figure 3: return and BC error of cemd1 against cemd4) and the course of each run
//! (best evaluation, when the EMD reward began to carry signal, the largest `r_g - r_gUB`).
//! Tables and figures use finished runs only. With `--controls CDIR` (repeatable), a section
//! "Against controls" sets each run beside the run of the same task, method and seed in CDIR
//! (`controls`): how an experiment that changes one setting is read. With `--summary-into FILE`
//! it also rewrites FILE's summary block ([`summary`]: RESULTS.md's first table).

pub mod controls;
pub mod figures;
pub mod runs;
pub mod stats;
pub mod summary;
pub mod tables;

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use serde_json::Value;

pub use stats::{welch_t_test, WelchResult};
pub use tables::{Cell, Metric, Table};

/// `cemd report DIR`: tables and figures of a sweep's results directory.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    /// The sweep's results directory (DIR/<task>/<method>/seed<k>/summary.json).
    pub dir: PathBuf,
    /// Where REPORT.md and the figures go (default: DIR).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also print every table cell as a JSON array on stdout.
    #[arg(long)]
    pub json: bool,
    /// Results directories whose runs are the controls of DIR's (same task, method and seed; the
    /// first directory that has one wins): adds the section "Against controls".
    #[arg(long)]
    pub controls: Vec<PathBuf>,
    /// A markdown file (RESULTS.md) whose block between `<!-- cemd report summary: begin -->` and
    /// `<!-- cemd report summary: end -->` is replaced by the summary table of DIR's runs.
    #[arg(long)]
    pub summary_into: Option<PathBuf>,
}

/// What `report` refuses.
#[derive(Debug)]
pub enum ReportError {
    /// DIR holds no `<task>/<method>/seed<k>/` run directory.
    NoRuns {
        dir: PathBuf,
    },
    /// A `summary.json` that does not parse, lacks a required key or has one of the wrong type.
    Summary {
        path: PathBuf,
        reason: String,
    },
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A figure that plotters could not draw.
    Figure {
        path: PathBuf,
        reason: String,
    },
    /// A `--summary-into` file without exactly one pair of summary markers, in order.
    Markers {
        path: PathBuf,
    },
}

impl fmt::Display for ReportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReportError::NoRuns { dir } => write!(
                f,
                "{}: no runs (expected <task>/<method>/seed<k>/ directories, as `cemd sweep` writes)",
                dir.display()
            ),
            ReportError::Summary { path, reason } => write!(f, "{}: {reason}", path.display()),
            ReportError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            ReportError::Figure { path, reason } => write!(f, "{}: drawing failed: {reason}", path.display()),
            ReportError::Markers { path } => write!(
                f,
                "{}: needs one line `{}` and, after it, one line `{}` around the summary block",
                path.display(),
                summary::BEGIN,
                summary::END
            ),
        }
    }
}

impl std::error::Error for ReportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ReportError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io { path: path.to_path_buf(), source }
}

/// The keys of `summary.json` that report reads (all required; the numbers may be null).
pub const SUMMARY_KEYS: &[&str] = &[
    "task",
    "method",
    "seed",
    "env_steps",
    "final_return",
    "final_return_std",
    "final_episodes",
    "final_emd",
    "expert_return",
];

/// A finished run's `summary.json` (the keys report reads).
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub task: String,
    pub method: String,
    pub seed: i64,
    pub env_steps: Option<u64>,
    /// Mean return of the final policy over the final evaluation's episodes.
    pub final_return: Option<f64>,
    pub final_return_std: Option<f64>,
    pub final_episodes: Option<u64>,
    /// Mean true EMD of the final policy against the demonstrations.
    pub final_emd: Option<f64>,
    /// The demonstrations' mean return.
    pub expert_return: Option<f64>,
    /// Training's wall time and mean updates/s (optional keys: absent or null reads as None).
    pub train_wall_s: Option<f64>,
    pub updates_per_s: Option<f64>,
}

impl Summary {
    /// Parses `summary.json` text; `path` names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ReportError> {
        let bad = |reason: String| ReportError::Summary { path: path.to_path_buf(), reason };
        let v: Value = serde_json::from_str(text).map_err(|e| bad(format!("not valid JSON: {e}")))?;
        let obj = v.as_object().ok_or_else(|| bad("not a JSON object".into()))?;
        let missing: Vec<&str> = SUMMARY_KEYS.iter().copied().filter(|k| !obj.contains_key(*k)).collect();
        if !missing.is_empty() {
            return Err(bad(format!("lacks required key(s) {}", missing.join(", "))));
        }
        let string = |k: &str| {
            obj[k]
                .as_str()
                .map(str::to_owned)
                .ok_or_else(|| bad(format!("`{k}` must be a string, got {}", obj[k])))
        };
        let number = |k: &str| match obj.get(k).unwrap_or(&Value::Null) {
            Value::Null => Ok(None),
            Value::Number(n) => Ok(n.as_f64()),
            other => Err(bad(format!("`{k}` must be a number or null, got {other}"))),
        };
        let count = |k: &str| match &obj[k] {
            Value::Null => Ok(None),
            Value::Number(n) if n.as_u64().is_some() => Ok(n.as_u64()),
            other => Err(bad(format!("`{k}` must be a non-negative integer or null, got {other}"))),
        };
        let seed = obj["seed"]
            .as_i64()
            .ok_or_else(|| bad(format!("`seed` must be an integer, got {}", obj["seed"])))?;
        Ok(Summary {
            task: string("task")?,
            method: string("method")?,
            seed,
            env_steps: count("env_steps")?,
            final_return: number("final_return")?,
            final_return_std: number("final_return_std")?,
            final_episodes: count("final_episodes")?,
            final_emd: number("final_emd")?,
            expert_return: number("expert_return")?,
            train_wall_s: number("train_wall_s")?,
            updates_per_s: number("updates_per_s")?,
        })
    }
}

/// `(env_steps, value)` points of one metrics.csv column, in file order, absent cells skipped.
pub type Series = Vec<(f64, f64)>;

/// One `<task>/<method>/seed<k>/` directory.
#[derive(Debug, Clone)]
pub struct Run {
    /// From the summary when finished, else from the directory names.
    pub task: String,
    pub method: String,
    pub seed: Option<i64>,
    pub dir: PathBuf,
    pub summary: Option<Summary>,
    /// Columns of metrics.csv by header name against env steps (empty if the file is absent).
    pub metrics: BTreeMap<String, Series>,
    /// `(updates, eval_return)`: where BC's evaluations, all at env step 0, came.
    pub eval_return_by_updates: Series,
}

impl Run {
    pub fn series(&self, column: &str) -> &[(f64, f64)] {
        self.metrics.get(column).map(Vec::as_slice).unwrap_or(&[])
    }

    /// The mean return of its evaluations made before it began to learn (the untrained actor:
    /// TD3's start steps leave several; [`before_learning`]), `None` where it has none.
    pub fn untrained_return(&self) -> Option<f64> {
        let returns: Vec<f64> = self
            .series("eval_return")
            .iter()
            .filter(|&&(x, _)| self.before_learning(x))
            .map(|&(_, r)| r)
            .collect();
        stats::mean(&returns)
    }

    /// Whether its metrics row at env step `x` came before it began to learn ([`before_learning`]).
    pub fn before_learning(&self, x: f64) -> bool {
        self.series("updates").iter().any(|&(ux, u)| ux == x && before_learning(x, u))
    }
}

/// Whether a row at `env_steps` with `updates` made comes from the start steps: fewer than one
/// update per 100 env steps. Once learning, TD3 makes about one per env step; during the start
/// steps some runs log a handful (halfcheetah's: 1-4 by 25k, because its slow evaluations fall
/// behind the actor, which passes the start steps while they are still due, and the loop makes
/// one update between overdue evaluations), which barely move the initial actor. BC (env step 0,
/// updates counted) is never before learning.
pub fn before_learning(env_steps: f64, updates: f64) -> bool {
    updates * 100.0 < env_steps
}

/// Everything under DIR.
#[derive(Debug, Clone)]
pub struct Results {
    pub dir: PathBuf,
    /// Sorted by task, method, seed.
    pub runs: Vec<Run>,
}

impl Results {
    pub fn finished(&self) -> impl Iterator<Item = (&Run, &Summary)> {
        self.runs.iter().filter_map(|r| Some((r, r.summary.as_ref()?)))
    }

    pub fn unfinished(&self) -> impl Iterator<Item = &Run> {
        self.runs.iter().filter(|r| r.summary.is_none())
    }

    /// Every task, sorted.
    pub fn tasks(&self) -> Vec<String> {
        self.runs.iter().map(|r| r.task.clone()).collect::<BTreeSet<_>>().into_iter().collect()
    }

    /// Every method: cemd1..cemd4 first, then the others alphabetically.
    pub fn methods(&self) -> Vec<String> {
        tables::order_methods(self.runs.iter().map(|r| r.method.as_str()))
    }
}

/// Parses metrics.csv text: every column by header name, `(env_steps, value)` for the rows where
/// both cells are finite numbers. Extra columns are kept, missing ones are simply absent.
pub fn parse_metrics(text: &str) -> BTreeMap<String, Series> {
    parse_metrics_against(text, "env_steps")
}

/// [`parse_metrics`] with another column (`updates`, say) as the x of every series.
pub fn parse_metrics_against(text: &str, x_column: &str) -> BTreeMap<String, Series> {
    let mut lines = text.lines();
    let Some(header) = lines.next() else { return BTreeMap::new() };
    let header: Vec<&str> = header.split(',').map(str::trim).collect();
    let Some(xi) = header.iter().position(|h| *h == x_column) else { return BTreeMap::new() };
    let mut out: BTreeMap<String, Series> = BTreeMap::new();
    for line in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |i: usize| cells.get(i).and_then(|c| c.parse::<f64>().ok()).filter(|v| v.is_finite());
        let Some(x) = num(xi) else { continue };
        for (i, name) in header.iter().enumerate() {
            if i != xi {
                if let Some(y) = num(i) {
                    out.entry((*name).to_owned()).or_default().push((x, y));
                }
            }
        }
    }
    out
}

fn subdirs(dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let path = entry.map_err(io_err(dir))?.path();
        if path.is_dir() {
            out.push(path);
        }
    }
    out.sort();
    Ok(out)
}

fn name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Reads every run under `dir`. Refuses a summary.json that does not parse or lacks a key, and a
/// `dir` with no run directory.
pub fn collect(dir: &Path) -> Result<Results, ReportError> {
    if !dir.is_dir() {
        let source = std::io::Error::new(std::io::ErrorKind::NotFound, "no such results directory");
        return Err(ReportError::Io { path: dir.to_path_buf(), source });
    }
    let mut runs = Vec::new();
    for task_dir in subdirs(dir)? {
        for method_dir in subdirs(&task_dir)? {
            for run_dir in subdirs(&method_dir)? {
                let dir_name = name(&run_dir);
                let Some(seed) = dir_name.strip_prefix("seed") else { continue };
                let summary_path = run_dir.join("summary.json");
                let summary = if summary_path.is_file() {
                    let text = std::fs::read_to_string(&summary_path).map_err(io_err(&summary_path))?;
                    Some(Summary::parse(&text, &summary_path)?)
                } else {
                    None
                };
                let metrics_path = run_dir.join("metrics.csv");
                let text = if metrics_path.is_file() {
                    std::fs::read_to_string(&metrics_path).map_err(io_err(&metrics_path))?
                } else {
                    String::new()
                };
                let metrics = parse_metrics(&text);
                let eval_return_by_updates =
                    parse_metrics_against(&text, "updates").remove("eval_return").unwrap_or_default();
                let (task, method, seed) = match &summary {
                    Some(s) => (s.task.clone(), s.method.clone(), Some(s.seed)),
                    None => (name(&task_dir), name(&method_dir), seed.parse().ok()),
                };
                runs.push(Run { task, method, seed, dir: run_dir, summary, metrics, eval_return_by_updates });
            }
        }
    }
    if runs.is_empty() {
        return Err(ReportError::NoRuns { dir: dir.to_path_buf() });
    }
    runs.sort_by(|a, b| (&a.task, &a.method, a.seed, &a.dir).cmp(&(&b.task, &b.method, b.seed, &b.dir)));
    Ok(Results { dir: dir.to_path_buf(), runs })
}

/// The four tables (return, normalised return, normalised with a floor, EMD) of finished runs.
pub fn build_tables(results: &Results) -> Vec<Table> {
    [Metric::Return, Metric::NormalizedReturn, Metric::FlooredReturn, Metric::Emd]
        .into_iter()
        .map(|m| Table::build(m, results))
        .collect()
}

/// Every cell of `tables` as the JSON array `--json` prints.
pub fn cells_json(tables: &[Table]) -> Value {
    Value::Array(tables.iter().flat_map(|t| t.cells.iter().map(Cell::to_json)).collect())
}

/// `cemd report`: writes OUT/REPORT.md and its figures; with `--json` prints every table cell.
pub fn run(args: &ReportArgs) -> anyhow::Result<()> {
    let results = collect(&args.dir)?;
    let summary_text = args.summary_into.as_deref().map(summary::read_checked).transpose()?;
    let out = args.out.clone().unwrap_or_else(|| args.dir.clone());
    std::fs::create_dir_all(&out).map_err(io_err(&out))?;
    let tables = build_tables(&results);
    let figs = figures::write_all(&results, &out)?;
    let mut md = tables::render_report(&results, &tables, &figs);
    if !args.controls.is_empty() {
        // A controls sweep that has not finished a run yet holds none; a missing directory is a typo.
        let controls = args
            .controls
            .iter()
            .map(|d| match collect(d) {
                Err(ReportError::NoRuns { .. }) if d.is_dir() => {
                    Ok(Results { dir: d.clone(), runs: Vec::new() })
                }
                other => other,
            })
            .collect::<Result<Vec<_>, _>>()?;
        md.push_str(&controls::markdown(&results, &controls::pairs(&results, &controls)));
    }
    md.push_str(&runs::markdown(&runs::courses(&results)));
    let report_path = out.join("REPORT.md");
    std::fs::write(&report_path, md).map_err(io_err(&report_path))?;
    if let (Some(path), Some(text)) = (&args.summary_into, &summary_text) {
        summary::write_into(path, text, &tables)?;
        eprintln!("report: summary block of {} rewritten", path.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&cells_json(&tables))?);
    }
    eprintln!(
        "report: {} ({} finished, {} unfinished runs; {} figures)",
        report_path.display(),
        results.finished().count(),
        results.unfinished().count(),
        figs.len()
    );
    Ok(())
}
