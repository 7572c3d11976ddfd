//! The run directory: everything a training run leaves for people to read.
//!
//! ```text
//! <run_dir>/config.toml          the resolved configuration
//! <run_dir>/metrics.csv          one row per log point (env steps, updates, losses, evaluation)
//! <run_dir>/events.out.tfevents.* TensorBoard scalars, the same values
//! <run_dir>/learning_curves.png  evaluation return and true EMD against env steps (and .svg)
//! <run_dir>/policy.safetensors   the latest policy (cemd_proto::policy format)
//! <run_dir>/checkpoint/          the run's checkpoint, for --resume (crate::resume)
//! <run_dir>/summary.json         final figures
//! ```

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::plots;
use crate::tensorboard::EventWriter;

/// The columns of `metrics.csv`, in order; values a row lacks are left empty.
pub const COLUMNS: &[&str] = &[
    "env_steps",
    "updates",
    "wall_s",
    "updates_per_s",
    "env_steps_per_s",
    "replay_size",
    "critic_loss_g",
    "critic_loss_ub",
    "critic_loss_lb",
    "actor_loss",
    "mean_q",
    "mean_lb_violation",
    "bc_error",
    "eval_return",
    "eval_return_std",
    "eval_emd",
    "eval_rg_minus_rub",
    "eval_imitation_return",
    "eval_progress",
    "train_return",
    // The TD reward's scale over the rows' window (r_g, or the env reward for an expert): a
    // vanished EMD reward shows here.
    "reward_mean",
    "reward_p10",
    "reward_p50",
    "reward_p90",
    "malformed",
    // Batches refused by a plausibility rule, and updates the guard skipped (both cumulative).
    "implausible",
    "skipped_updates",
    // The longest the learner waited for data in the row's window (`data_wait`), in seconds.
    "longest_data_wait_s",
    // SAC: the policy's entropy (-mean log pi) and the temperature alpha.
    "entropy",
    "temperature",
];

/// One log point: values by column name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Row {
    values: Vec<(&'static str, f64)>,
}

impl Row {
    pub fn set(&mut self, column: &'static str, value: f64) -> &mut Self {
        debug_assert!(COLUMNS.contains(&column), "unknown metrics column {column}");
        self.values.retain(|(c, _)| *c != column);
        self.values.push((column, value));
        self
    }

    pub fn get(&self, column: &str) -> Option<f64> {
        self.values.iter().find(|(c, _)| *c == column).map(|(_, v)| *v)
    }
}

pub struct RunDir {
    root: PathBuf,
    csv: BufWriter<File>,
    events: EventWriter,
    rows: Vec<Row>,
}

impl RunDir {
    /// Creates (or reopens, appending) a run directory and writes the resolved config into it.
    /// Opens `root` for a run. A fresh run (`resume` false) replaces what an earlier run left
    /// there (metrics, event files, best policy, summary) so its curves are not mixed into the
    /// new one's; a resumed run appends to them.
    pub fn create(root: &Path, resolved_config_toml: &str, resume: bool) -> std::io::Result<Self> {
        fs::create_dir_all(root)?;
        if !resume {
            Self::clear_earlier_run(root)?;
        }
        fs::write(root.join("config.toml"), resolved_config_toml)?;
        let csv_path = root.join("metrics.csv");
        let fresh = !csv_path.exists();
        let mut csv = BufWriter::new(fs::OpenOptions::new().create(true).append(true).open(&csv_path)?);
        if fresh {
            writeln!(csv, "{}", COLUMNS.join(","))?;
        }
        let events = EventWriter::create(root)?;
        Ok(RunDir { root: root.to_path_buf(), csv, events, rows: Vec::new() })
    }

    /// Reopens the run directory of an interrupted run at its checkpoint: `metrics.csv` keeps its
    /// first `rows` data rows (those logged after the checkpoint are dropped, so the resumed run
    /// logs each evaluation once), and TensorBoard's events are rewritten from them into one file.
    /// A file written by an earlier build with fewer columns is rewritten in this build's columns.
    /// Fewer rows than the checkpoint counted, or an unknown column, are refused.
    pub fn resume(root: &Path, resolved_config_toml: &str, rows: usize) -> std::io::Result<Self> {
        let invalid = |msg: String| std::io::Error::new(std::io::ErrorKind::InvalidData, msg);
        let csv_path = root.join("metrics.csv");
        let text = fs::read_to_string(&csv_path)?;
        let mut lines = text.lines();
        let mut header: Vec<&'static str> = Vec::new();
        for name in lines.next().unwrap_or_default().split(',') {
            let known = COLUMNS.iter().find(|c| **c == name).ok_or_else(|| {
                invalid(format!("{}: column `{name}` is not one this build writes", csv_path.display()))
            })?;
            header.push(known);
        }
        let kept: Vec<&str> = lines.take(rows).collect();
        if kept.len() < rows {
            return Err(invalid(format!(
                "{} has {} rows, the checkpoint counted {rows}",
                csv_path.display(),
                kept.len()
            )));
        }
        let mut parsed = Vec::with_capacity(rows);
        for line in &kept {
            let mut row = Row::default();
            for (column, cell) in header.iter().zip(line.split(',')) {
                if !cell.is_empty() {
                    let v = cell
                        .parse::<f64>()
                        .map_err(|_| invalid(format!("{}: `{cell}` is not a number", csv_path.display())))?;
                    row.set(column, v);
                }
            }
            parsed.push(row);
        }
        let mut body = COLUMNS.join(",");
        body.push('\n');
        for row in &parsed {
            body.push_str(&Self::csv_line(row));
            body.push('\n');
        }
        cemd_proto::durable::write_atomic(&csv_path, body.as_bytes())?;
        for entry in fs::read_dir(root)? {
            let path = entry?.path();
            if path.file_name().is_some_and(|n| n.to_string_lossy().starts_with("events.out.tfevents.")) {
                fs::remove_file(&path)?;
            }
        }
        fs::write(root.join("config.toml"), resolved_config_toml)?;
        let csv = BufWriter::new(fs::OpenOptions::new().append(true).open(&csv_path)?);
        let mut events = EventWriter::create(root)?;
        for row in &parsed {
            events.scalars(Self::step_of(row), &Self::scalars_of(row))?;
        }
        events.flush()?;
        Ok(RunDir { root: root.to_path_buf(), csv, events, rows: parsed })
    }

    fn csv_line(row: &Row) -> String {
        let cells: Vec<String> = COLUMNS
            .iter()
            .map(|c| match row.get(c) {
                Some(v) if v.is_finite() => format!("{v}"),
                _ => String::new(),
            })
            .collect();
        cells.join(",")
    }

    fn step_of(row: &Row) -> u64 {
        row.get("env_steps").unwrap_or(0.0) as u64
    }

    fn scalars_of(row: &Row) -> Vec<(&str, f64)> {
        row.values.iter().filter(|(c, _)| *c != "env_steps").copied().collect()
    }

    fn clear_earlier_run(root: &Path) -> std::io::Result<()> {
        for entry in fs::read_dir(root)? {
            let path = entry?.path();
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let earlier = matches!(name.as_str(), "metrics.csv" | "best_policy.safetensors" | "summary.json")
                || name.starts_with("events.out.tfevents.");
            if earlier && path.is_file() {
                tracing::warn!(file = %path.display(), "replacing a file of an earlier run");
                fs::remove_file(&path)?;
            }
            // An earlier run's checkpoint must not be resumed into this one.
            let checkpoint =
                matches!(name.as_str(), "checkpoint" | "checkpoint.partial" | "checkpoint.previous");
            if checkpoint && path.is_dir() {
                tracing::warn!(dir = %path.display(), "removing an earlier run's checkpoint");
                fs::remove_dir_all(&path)?;
            }
        }
        Ok(())
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn checkpoint_dir(&self) -> PathBuf {
        self.root.join("checkpoint")
    }

    /// Appends a row to the CSV and TensorBoard, and keeps it for the plots.
    pub fn log(&mut self, row: Row) -> std::io::Result<()> {
        writeln!(self.csv, "{}", Self::csv_line(&row))?;
        self.csv.flush()?;
        self.events.scalars(Self::step_of(&row), &Self::scalars_of(&row))?;
        self.events.flush()?;
        self.rows.push(row);
        Ok(())
    }

    pub fn rows(&self) -> &[Row] {
        &self.rows
    }

    /// Redraws `learning_curves.png` and `.svg` from the rows logged so far.
    pub fn plot(&self, title: &str) -> Result<(), String> {
        plots::learning_curves(&self.rows, title, &self.root.join("learning_curves"))
    }

    pub fn write_file(&self, name: &str, bytes: &[u8]) -> std::io::Result<()> {
        let tmp = self.root.join(format!(".{name}.tmp"));
        fs::write(&tmp, bytes)?;
        fs::rename(tmp, self.root.join(name))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_reach_csv_tensorboard_and_plots() {
        let dir = tempfile::tempdir().unwrap();
        let mut run = RunDir::create(dir.path(), "seed = 1\n", false).unwrap();
        for i in 0..5 {
            let mut row = Row::default();
            row.set("env_steps", (i * 1000) as f64).set("updates", (i * 900) as f64);
            if i % 2 == 0 {
                row.set("eval_return", i as f64 * 10.0).set("eval_emd", 5.0 - i as f64);
            }
            run.log(row).unwrap();
        }
        run.plot("test").unwrap();
        let csv = fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 6);
        assert_eq!(lines[0].split(',').count(), COLUMNS.len());
        assert!(lines[3].starts_with("2000,1800,"));
        assert!(dir.path().join("learning_curves.png").metadata().unwrap().len() > 1000);
        assert!(fs::read_to_string(dir.path().join("learning_curves.svg")).unwrap().contains("<svg"));
        assert_eq!(fs::read_to_string(dir.path().join("config.toml")).unwrap(), "seed = 1\n");
    }

    #[test]
    fn a_resume_keeps_the_checkpointed_rows_in_this_builds_columns_and_refuses_what_does_not_fit() {
        let dir = tempfile::tempdir().unwrap();
        // An earlier build's file: fewer columns, three rows, the last logged after the checkpoint.
        let old = "env_steps,updates,eval_return\n1000,1,5\n2000,1001,7.5\n3000,2001,9\n";
        fs::write(dir.path().join("metrics.csv"), old).unwrap();
        let mut run = RunDir::resume(dir.path(), "seed = 1\n", 2).unwrap();
        assert_eq!(run.rows().len(), 2);
        assert_eq!(run.rows()[1].get("eval_return"), Some(7.5));
        let mut row = Row::default();
        row.set("env_steps", 3000.0).set("eval_return", 8.0).set("reward_p90", 0.5);
        run.log(row).unwrap();
        let csv = fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], COLUMNS.join(","));
        assert_eq!(lines.len(), 4);
        let cell = |line: &str, column: &str| {
            let i = COLUMNS.iter().position(|c| *c == column).unwrap();
            line.split(',').nth(i).unwrap().to_string()
        };
        assert_eq!((cell(lines[1], "env_steps"), cell(lines[1], "eval_return")), ("1000".into(), "5".into()));
        assert_eq!((cell(lines[2], "updates"), cell(lines[2], "eval_return")), ("1001".into(), "7.5".into()));
        assert_eq!(
            (cell(lines[3], "env_steps"), cell(lines[3], "reward_p90")),
            ("3000".into(), "0.5".into())
        );
        let events: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with("events.out"))
            .collect();
        assert_eq!(events.len(), 1, "TensorBoard is rewritten into one file");
        drop(run);
        let err = RunDir::resume(dir.path(), "", 9).err().unwrap().to_string();
        assert!(err.contains("has 3 rows, the checkpoint counted 9"), "{err}");
        fs::write(dir.path().join("metrics.csv"), "env_steps,bogus\n1,2\n").unwrap();
        let err = RunDir::resume(dir.path(), "", 1).err().unwrap().to_string();
        assert!(err.contains("`bogus`"), "{err}");
    }

    #[test]
    fn a_fresh_run_replaces_an_earlier_runs_rows_and_a_resumed_one_appends() {
        let dir = tempfile::tempdir().unwrap();
        let log_rows = |resume: bool, n: usize| {
            let mut run = RunDir::create(dir.path(), "seed = 1\n", resume).unwrap();
            for i in 0..n {
                let mut row = Row::default();
                row.set("env_steps", i as f64);
                run.log(row).unwrap();
            }
        };
        let data_lines = || fs::read_to_string(dir.path().join("metrics.csv")).unwrap().lines().count() - 1;
        let event_files = || {
            fs::read_dir(dir.path())
                .unwrap()
                .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with("events.out"))
                .count()
        };
        log_rows(false, 3);
        fs::write(dir.path().join("best_policy.safetensors"), b"earlier").unwrap();
        log_rows(true, 2);
        assert_eq!(data_lines(), 5);
        log_rows(false, 1);
        assert_eq!(data_lines(), 1);
        assert_eq!(event_files(), 1);
        assert!(!dir.path().join("best_policy.safetensors").exists());
    }
}
