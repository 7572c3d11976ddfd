//! Child processes of the launcher: started with their output in log files, watched, and stopped
//! together (SIGTERM, then SIGKILL after a grace period) when the run ends, fails or is interrupted.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

pub struct Child {
    pub name: String,
    process: std::process::Child,
    log: PathBuf,
}

/// How the watched run ended.
#[derive(Debug, PartialEq)]
pub enum Ending {
    /// The child we waited for exited successfully.
    Finished,
    /// Ctrl-C (or SIGTERM) reached the launcher.
    Interrupted,
}

#[derive(Default)]
pub struct Supervisor {
    children: Vec<Child>,
}

/// The last `lines` lines of a log file, for error messages.
pub fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

impl Supervisor {
    /// Starts `program args...` with extra environment `vars` and stdout and stderr in `log`.
    pub fn spawn(
        &mut self,
        name: &str,
        program: &Path,
        args: &[String],
        vars: &[(&str, String)],
        log: &Path,
    ) -> anyhow::Result<()> {
        let out = File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone()?;
        let mut command = Command::new(program);
        command
            .args(args)
            .env("CEMD_NO_PROGRESS", "1")
            .envs(vars.iter().map(|(k, v)| (*k, v.as_str())))
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err);
        // A child must not outlive a launcher killed with SIGKILL (which runs no cleanup): an
        // orphaned learner would go on writing the run directory that a resumed run then uses.
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
            unsafe {
                command.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                    Ok(())
                });
            }
        }
        let process = command.spawn().with_context(|| format!("starting {name} ({})", program.display()))?;
        tracing::info!(name, pid = process.id(), log = %log.display(), "started");
        self.children.push(Child { name: name.to_string(), process, log: log.to_path_buf() });
        Ok(())
    }

    fn failure(child: &Child, status: ExitStatus) -> anyhow::Error {
        anyhow::anyhow!(
            "{} exited with {status}; the end of its log ({}):\n{}",
            child.name,
            child.log.display(),
            log_tail(&child.log, 20)
        )
    }

    /// Polls until child `main` exits successfully, another child exits (any exit of a long-running
    /// component is a failure), or `stop` is set. `tick` runs between polls (progress display).
    pub fn watch(&mut self, main: &str, stop: &AtomicBool, mut tick: impl FnMut()) -> anyhow::Result<Ending> {
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(Ending::Interrupted);
            }
            for child in &mut self.children {
                if let Some(status) = child.process.try_wait()? {
                    if child.name == main && status.success() {
                        return Ok(Ending::Finished);
                    }
                    return Err(Self::failure(child, status));
                }
            }
            tick();
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Fails if a child has already exited (used while waiting for components to come up).
    pub fn check_running(&mut self) -> anyhow::Result<()> {
        for child in &mut self.children {
            if let Some(status) = child.process.try_wait()? {
                return Err(Self::failure(child, status));
            }
        }
        Ok(())
    }

    /// Asks every child to stop (SIGTERM), waits up to `grace`, then kills what is left.
    pub fn shutdown(&mut self, grace: Duration) {
        for child in &mut self.children {
            if matches!(child.process.try_wait(), Ok(None)) {
                // SAFETY: kill(2) on a pid we spawned and have not reaped.
                unsafe {
                    libc::kill(child.process.id() as libc::pid_t, libc::SIGTERM);
                }
            }
        }
        let deadline = Instant::now() + grace;
        for child in &mut self.children {
            loop {
                match child.process.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if Instant::now() >= deadline => {
                        tracing::warn!(name = %child.name, "did not stop in time; killing it");
                        let _ = child.process.kill();
                        let _ = child.process.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(50)),
                }
            }
        }
        self.children.clear();
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.shutdown(Duration::from_secs(5));
    }
}

/// Refuses a program path that does not exist, naming it.
pub fn check_program(path: &Path) -> anyhow::Result<()> {
    if !path.exists() {
        bail!("cannot find the program {}", path.display());
    }
    Ok(())
}
