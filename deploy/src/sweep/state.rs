//! Where each run of a sweep stands, read from its files alone (so `--status` runs nothing), and
//! the lock that keeps two sweeps from training the same run at once.

use std::fmt::Write as _;
use std::os::fd::AsRawFd;
use std::path::Path;

use anyhow::Context;
use cemd_learner::resume::{self, RunState};

use super::{Dirs, RunSpec, SweepRunSummary};

/// One run's state.
#[derive(Debug, Clone, PartialEq)]
pub enum RunStatus {
    /// Not started (or killed before its first checkpoint).
    Pending,
    /// Another process holds the run's lock.
    Running { env_steps: u64 },
    /// Stopped or killed; resumes from this many env steps.
    Interrupted { env_steps: u64 },
    /// Training ended; its final evaluation and results are still to be written.
    Trained,
    /// Its last attempt failed with this error (rerunning retries it).
    Failed { env_steps: u64, error: String },
    /// Its results are written.
    Done(Box<SweepRunSummary>),
}

pub fn status(spec: &RunSpec, dirs: &Dirs) -> anyhow::Result<RunStatus> {
    let summary_path = dirs.results_of(spec).join("summary.json");
    if summary_path.is_file() {
        let text = std::fs::read_to_string(&summary_path)?;
        let summary: SweepRunSummary = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a sweep run summary", summary_path.display()))?;
        return Ok(RunStatus::Done(Box::new(summary)));
    }
    let work = dirs.work_of(spec);
    let state = resume::state(&work).unwrap_or(RunState::Fresh);
    let env_steps = state.progress().map_or(0, |p| p.env_steps);
    if RunLock::is_held(&work) {
        return Ok(RunStatus::Running { env_steps: env_steps_of(&work) });
    }
    if let Ok(error) = std::fs::read_to_string(work.join("failed.txt")) {
        return Ok(RunStatus::Failed { env_steps, error });
    }
    Ok(match state {
        RunState::Fresh => RunStatus::Pending,
        RunState::Interrupted(p) => RunStatus::Interrupted { env_steps: p.env_steps },
        RunState::Finished(_) => RunStatus::Trained,
    })
}

/// The env steps a run directory has reached: its last metrics row, else its checkpoint.
pub fn env_steps_of(work: &Path) -> u64 {
    last_row(&work.join("metrics.csv"))
        .map(|r| r.env_steps)
        .or_else(|| resume::state(work).ok().and_then(|s| s.progress().map(|p| p.env_steps)))
        .unwrap_or(0)
}

/// What the progress display shows of a run: its last metrics row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LastRow {
    pub env_steps: u64,
    pub updates_per_s: f64,
    pub eval_return: f64,
}

pub fn last_row(csv: &Path) -> Option<LastRow> {
    let text = std::fs::read_to_string(csv).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let last: Vec<&str> = lines.last()?.split(',').collect();
    let get = |name: &str| -> Option<f64> {
        let i = header.iter().position(|h| *h == name)?;
        last.get(i)?.parse().ok()
    };
    Some(LastRow {
        env_steps: get("env_steps")? as u64,
        updates_per_s: get("updates_per_s").unwrap_or(f64::NAN),
        eval_return: get("eval_return").unwrap_or(f64::NAN),
    })
}

/// The table `cemd sweep --status` prints.
pub fn status_table(runs: &[RunSpec], dirs: &Dirs) -> anyhow::Result<String> {
    let mut out = String::new();
    writeln!(out, "results: {}\nwork:    {}\n", dirs.results.display(), dirs.work.display())?;
    writeln!(out, "| run | state | env steps | final return | final EMD |")?;
    writeln!(out, "|---|---|---|---|---|")?;
    let mut done = 0;
    for spec in runs {
        let planned = spec.config.total_env_steps;
        let (state, steps, ret, emd) = match status(spec, dirs)? {
            RunStatus::Pending => ("pending".to_string(), 0, String::new(), String::new()),
            RunStatus::Running { env_steps } => ("running".into(), env_steps, String::new(), String::new()),
            RunStatus::Interrupted { env_steps } => {
                ("interrupted".into(), env_steps, String::new(), String::new())
            }
            RunStatus::Trained => ("trained, to evaluate".into(), planned, String::new(), String::new()),
            RunStatus::Failed { env_steps, error } => (
                format!("failed: {}", error.lines().next().unwrap_or_default()),
                env_steps,
                String::new(),
                String::new(),
            ),
            RunStatus::Done(s) => {
                done += 1;
                (
                    "done".into(),
                    s.env_steps,
                    format!("{:.1} ± {:.1}", s.final_return, s.final_return_std),
                    s.final_emd.map(|e| format!("{e:.3}")).unwrap_or_default(),
                )
            }
        };
        writeln!(out, "| {} | {state} | {steps} / {planned} | {ret} | {emd} |", spec.label())?;
    }
    writeln!(out, "\n{done} of {} runs done", runs.len())?;
    Ok(out)
}

/// An exclusive advisory lock on a run's work directory (`flock`), released when dropped or when
/// its process dies however it dies, so a killed sweep never leaves a stale lock behind.
pub struct RunLock {
    _file: std::fs::File,
}

impl RunLock {
    fn path(work: &Path) -> std::path::PathBuf {
        work.join(".lock")
    }

    /// Takes the lock, or `None` when another process holds it.
    pub fn try_acquire(work: &Path) -> anyhow::Result<Option<RunLock>> {
        let path = Self::path(work);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        // SAFETY: flock on a file descriptor this function owns for the lock's lifetime.
        let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if rc != 0 {
            let error = std::io::Error::last_os_error();
            anyhow::ensure!(
                error.raw_os_error() == Some(libc::EWOULDBLOCK),
                "locking {}: {error}",
                path.display()
            );
            return Ok(None);
        }
        Ok(Some(RunLock { _file: file }))
    }

    pub fn is_held(work: &Path) -> bool {
        let Ok(file) = std::fs::File::open(Self::path(work)) else { return false };
        // SAFETY: as above; a lock taken here is released at once.
        let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if rc == 0 {
            unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_UN) };
        }
        rc != 0
    }
}
