//! Resident memory of a run's processes over time (`rss_every_s` in `cemd up`'s config): one CSV
//! row per sample, `wall_s,env_steps,launcher_kib,<child>_kib...`, from `/proc/<pid>/status`
//! (`VmRSS`). A soak run's memory must be flat once its replay has filled; this is how it is read.

use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;

/// The resident set of process `pid` in KiB (`None` where it is gone or this is not Linux).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// `rss.csv` being written.
pub struct RssLog {
    out: std::io::BufWriter<std::fs::File>,
    every: Duration,
    started: Instant,
    last: Option<Instant>,
    /// The children's names, as in the header (fixed by the first sample).
    columns: Option<Vec<String>>,
}

impl RssLog {
    pub fn create(path: &Path, every_s: f64) -> anyhow::Result<RssLog> {
        let every = Duration::try_from_secs_f64(every_s)
            .ok()
            .filter(|d| !d.is_zero())
            .with_context(|| format!("rss_every_s must be a positive number of seconds, got {every_s}"))?;
        let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Ok(RssLog {
            out: std::io::BufWriter::new(file),
            every,
            started: Instant::now(),
            last: None,
            columns: None,
        })
    }

    /// Writes a row if a sample is due: the launcher's RSS and each child's (empty while one is
    /// dead), by `children` (name, pid).
    pub fn sample(&mut self, children: &[(String, u32)], env_steps: u64) -> anyhow::Result<()> {
        if self.last.is_some_and(|t| t.elapsed() < self.every) {
            return Ok(());
        }
        self.last = Some(Instant::now());
        if self.columns.is_none() {
            let names: Vec<String> = children.iter().map(|(n, _)| n.clone()).collect();
            let header: Vec<String> = names.iter().map(|n| format!("{n}_kib")).collect();
            writeln!(self.out, "wall_s,env_steps,launcher_kib,{}", header.join(","))?;
            self.columns = Some(names);
        }
        let Some(columns) = &self.columns else { return Ok(()) };
        let cell = |pid: Option<u32>| pid.and_then(rss_kib).map(|k| k.to_string()).unwrap_or_default();
        let cells: Vec<String> = columns
            .iter()
            .map(|name| cell(children.iter().find(|(n, _)| n == name).map(|(_, p)| *p)))
            .collect();
        writeln!(
            self.out,
            "{:.1},{env_steps},{},{}",
            self.started.elapsed().as_secs_f64(),
            cell(Some(std::process::id())),
            cells.join(",")
        )?;
        self.out.flush()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_hold_each_processs_resident_memory_and_a_dead_ones_is_empty() {
        let own = rss_kib(std::process::id()).expect("this process's VmRSS");
        assert!(own > 100, "{own} KiB");
        assert_eq!(rss_kib(u32::MAX), None);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rss.csv");
        let mut log = RssLog::create(&path, 0.05).unwrap();
        let children = vec![("learner".to_string(), std::process::id()), ("actor-0".to_string(), u32::MAX)];
        log.sample(&children, 10).unwrap();
        log.sample(&children, 20).unwrap();
        std::thread::sleep(Duration::from_millis(60));
        log.sample(&children, 30).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "wall_s,env_steps,launcher_kib,learner_kib,actor-0_kib");
        assert_eq!(lines.len(), 3, "one row per interval: {text}");
        let cells: Vec<&str> = lines[2].split(',').collect();
        assert_eq!(cells[1], "30");
        assert!(cells[2].parse::<u64>().unwrap() > 100 && cells[3].parse::<u64>().unwrap() > 100);
        assert_eq!(cells[4], "", "a process that is gone has no value");
        for bad in [0.0, -1.0, f64::NAN, 1e300] {
            assert!(RssLog::create(&path, bad).is_err(), "{bad}");
        }
    }
}
