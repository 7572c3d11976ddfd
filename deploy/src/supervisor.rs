//! Child processes of the launcher: started with their output in log files, watched, restarted
//! when they die (a dead worker is routine, as in Launchpad or Ray), and stopped together (SIGTERM,
//! then SIGKILL after a grace period) when the run ends, fails or is interrupted. A child that dies
//! more than `max_restarts` times within `window` ends the run with its log's tail.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};

/// When a dead child is started again.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RestartPolicy {
    /// Restarts of one child within `window_s` before the run is given up (0: never restart).
    pub max_restarts: u32,
    pub window_s: u64,
    /// The first restart is immediate; each further one within the window waits twice as long,
    /// from this, up to 10 s.
    pub backoff_ms: u64,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        RestartPolicy { max_restarts: 5, window_s: 60, backoff_ms: 250 }
    }
}

/// The arguments of a restart: the same as the first start, or chosen when it happens (the
/// learner resumes from its checkpoint once it has one).
pub type RestartArgs = Box<dyn FnMut() -> Vec<String> + Send>;

pub struct Child {
    pub name: String,
    process: std::process::Child,
    log: PathBuf,
    program: PathBuf,
    vars: Vec<(String, String)>,
    restart_args: RestartArgs,
    /// When it died, within the policy's window.
    deaths: Vec<Instant>,
    /// Restarts over the whole run.
    restarts: u64,
    /// Dead and waiting for its backoff to pass.
    respawn_at: Option<Instant>,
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
    policy: RestartPolicy,
}

/// The last `lines` lines of a log file, for error messages.
pub fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

impl Supervisor {
    pub fn new(policy: RestartPolicy) -> Self {
        Supervisor { children: Vec::new(), policy }
    }

    /// Starts `program args...` with extra environment `vars` and stdout and stderr in `log`; it is
    /// restarted with the same arguments if it dies.
    pub fn spawn(
        &mut self,
        name: &str,
        program: &Path,
        args: &[String],
        vars: &[(&str, String)],
        log: &Path,
    ) -> anyhow::Result<()> {
        let same = args.to_vec();
        self.spawn_restartable(name, program, args, vars, log, Box::new(move || same.clone()))
    }

    /// As [`Supervisor::spawn`], with the arguments of each restart from `restart_args`.
    pub fn spawn_restartable(
        &mut self,
        name: &str,
        program: &Path,
        args: &[String],
        vars: &[(&str, String)],
        log: &Path,
        restart_args: RestartArgs,
    ) -> anyhow::Result<()> {
        let vars: Vec<(String, String)> = vars.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
        let process = Self::start(name, program, args, &vars, log, false)?;
        self.children.push(Child {
            name: name.to_string(),
            process,
            log: log.to_path_buf(),
            program: program.to_path_buf(),
            vars,
            restart_args,
            deaths: Vec::new(),
            restarts: 0,
            respawn_at: None,
        });
        Ok(())
    }

    /// Restarts over the run, by child name.
    pub fn restarts(&self) -> std::collections::BTreeMap<String, u64> {
        self.children.iter().map(|c| (c.name.clone(), c.restarts)).collect()
    }

    /// The process id of a running child (for tests and tools that inject faults).
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.children.iter().find(|c| c.name == name).map(|c| c.process.id())
    }

    /// Every child's name and process id (a dead one waiting for its restart keeps its old id).
    pub fn pids(&self) -> Vec<(String, u32)> {
        self.children.iter().map(|c| (c.name.clone(), c.process.id())).collect()
    }

    fn start(
        name: &str,
        program: &Path,
        args: &[String],
        vars: &[(String, String)],
        log: &Path,
        append: bool,
    ) -> anyhow::Result<std::process::Child> {
        // A restart appends, so the log of the life that died is kept above it.
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(append)
            .write(true)
            .truncate(!append)
            .open(log)
            .with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone()?;
        let mut command = Command::new(program);
        command
            .args(args)
            .env("CEMD_NO_PROGRESS", "1")
            .envs(vars.iter().map(|(k, v)| (k.as_str(), v.as_str())))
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
        Ok(process)
    }

    fn failure(child: &Child, status: ExitStatus) -> anyhow::Error {
        anyhow::anyhow!(
            "{} exited with {status}; the end of its log ({}):\n{}",
            child.name,
            child.log.display(),
            log_tail(&child.log, 20)
        )
    }

    /// Polls until child `main` exits successfully or `stop` is set. Any other exit of a
    /// long-running component is a death: the child is restarted after its backoff, or, past the
    /// policy's restarts within its window, the run fails. `tick` runs between polls.
    pub fn watch(
        &mut self,
        main: &str,
        stop: &AtomicBool,
        mut tick: impl FnMut(&Supervisor),
    ) -> anyhow::Result<Ending> {
        let policy = self.policy;
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(Ending::Interrupted);
            }
            for child in &mut self.children {
                if let Some(at) = child.respawn_at {
                    if Instant::now() >= at {
                        let args = (child.restart_args)();
                        child.process =
                            Self::start(&child.name, &child.program, &args, &child.vars, &child.log, true)?;
                        child.respawn_at = None;
                        child.restarts += 1;
                    }
                    continue;
                }
                let Some(status) = child.process.try_wait()? else { continue };
                if child.name == main && status.success() {
                    return Ok(Ending::Finished);
                }
                let window = Duration::from_secs(policy.window_s);
                child.deaths.retain(|t| t.elapsed() < window);
                if child.deaths.len() as u32 >= policy.max_restarts {
                    let failure = Self::failure(child, status);
                    return Err(failure.context(format!(
                        "{} died {} times within {} s; giving up",
                        child.name,
                        child.deaths.len() + 1,
                        policy.window_s
                    )));
                }
                let backoff = match child.deaths.len() {
                    0 => Duration::ZERO,
                    n => Duration::from_millis(policy.backoff_ms.saturating_mul(1 << (n - 1).min(10)))
                        .min(Duration::from_secs(10)),
                };
                tracing::warn!(name = %child.name, %status, ?backoff, "a component died; restarting it");
                child.deaths.push(Instant::now());
                child.respawn_at = Some(Instant::now() + backoff);
            }
            tick(self);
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
