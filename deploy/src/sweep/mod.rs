//! `cemd sweep PLAN.toml`: a grid of runs that survives interruptions. Each run trains in a work
//! directory (checkpoints, replay: large, outside the repository) and, once trained, its final
//! policy is evaluated and its small results (`summary.json`, `metrics.csv`, `config.toml`) are
//! written to the results directory, meant to be committed. Rerunning the same command skips what
//! is done, resumes what was interrupted (`cemd up --resume`) and starts the rest; Ctrl-C or a
//! kill -9 at any moment leaves everything resumable. Several sweeps may share one grid (its work
//! and results directories): each run's lock lets one of them train it, and the others skip it.
//!
//! ```text
//! RESULTS/plan.toml                              the plan, as given (unless it runs a part of the
//!                                                recorded one: then RESULTS/plans/, see `record`)
//! RESULTS/<task>/<method>/seed<k>/summary.json   written last: its presence means the run is done
//! RESULTS/<task>/<method>/seed<k>/metrics.csv    every evaluation row of training
//! RESULTS/<task>/<method>/seed<k>/config.toml    the run's resolved `cemd up` configuration
//! WORK/<task>/<method>/seed<k>/                  the run directory (`cemd up`'s), with its checkpoint
//! ```

pub mod plan;
pub mod record;
pub mod state;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use cemd_actor::rollout::derive_seed;
use cemd_learner::evaluation::{evaluate, EvalReport, ExpertScoring};
use cemd_proto::demos::Demonstrations;
use cemd_reward_server::ExpertSet;
use serde::{Deserialize, Serialize};

pub use plan::{Plan, RunSpec};
pub use state::{RunLock, RunStatus};

use crate::up::up;

#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// The plan (TOML): tasks x methods x seeds, steps, demonstrations, overrides.
    pub plan: PathBuf,
    /// Where each run's small results go (default: `results/<name>`).
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// Where runs train: checkpoints and replay (default: `$CEMD_WORK`, or the user's cache
    /// directory, `~/.cache/cemd/sweeps`, then `/<name>`).
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// Runs at once (overrides the plan's `jobs`).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// The first embedded router's port, one per job slot from it on (overrides the plan's
    /// `port`: a second sweep on the same plan needs its own).
    #[arg(long)]
    pub port: Option<u16>,
    /// Print every run's state and exit without running anything.
    #[arg(long)]
    pub status: bool,
}

/// A finished run's `summary.json` in the results directory: what the tables are made of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRunSummary {
    pub plan: String,
    pub run: String,
    pub task: String,
    pub method: String,
    pub seed: u64,
    /// Env steps learned from.
    pub env_steps: u64,
    pub updates: u64,
    /// Table 1's figure: the final policy's mean return over `final_episodes` deterministic
    /// episodes (seeded apart from the training evaluations).
    pub final_return: f64,
    pub final_return_std: f64,
    pub final_episodes: usize,
    pub final_progress: f64,
    /// Table 2's figure: the final policy's mean true EMD to the demonstrations' expert set.
    pub final_emd: Option<f64>,
    pub final_rg_minus_rub: Option<f64>,
    /// The demonstrations' mean episode return (for normalised scores), where they record rewards.
    pub expert_return: Option<f64>,
    /// The last training evaluation (`eval_episodes` episodes), for comparison.
    pub last_eval_return: Option<f64>,
    /// Wall seconds of training, across its interruptions, and its update rate.
    pub train_wall_s: f64,
    pub updates_per_s: f64,
    pub demos: Option<PathBuf>,
    /// Component restarts during training (the launcher's supervision), by component.
    #[serde(default)]
    pub restarts: std::collections::BTreeMap<String, u64>,
}

/// The sweep's directories.
#[derive(Debug, Clone)]
pub struct Dirs {
    pub results: PathBuf,
    pub work: PathBuf,
}

impl Dirs {
    pub fn resolve(args: &SweepArgs, plan: &Plan) -> Dirs {
        let results = args.results.clone().unwrap_or_else(|| PathBuf::from("results").join(&plan.name));
        let work = args.work.clone().unwrap_or_else(|| default_work_root().join(&plan.name));
        Dirs { results, work }
    }

    pub fn work_of(&self, run: &RunSpec) -> PathBuf {
        self.work.join(&run.rel_dir)
    }

    pub fn results_of(&self, run: &RunSpec) -> PathBuf {
        self.results.join(&run.rel_dir)
    }
}

/// `$CEMD_WORK`, else `$XDG_CACHE_HOME/cemd/sweeps`, else `~/.cache/cemd/sweeps`.
fn default_work_root() -> PathBuf {
    if let Some(w) = std::env::var_os("CEMD_WORK") {
        return PathBuf::from(w);
    }
    let cache = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    cache.join("cemd").join("sweeps")
}

/// `cemd sweep`.
pub fn run(args: &SweepArgs, stop: &Arc<AtomicBool>) -> anyhow::Result<()> {
    let mut plan = Plan::read(&args.plan)?;
    plan.port = args.port.unwrap_or(plan.port);
    let runs = plan.runs()?;
    let dirs = Dirs::resolve(args, &plan);
    let jobs = args.jobs.unwrap_or(plan.jobs).max(1);
    anyhow::ensure!(
        plan.port >= 1 && plan.port as usize + jobs - 1 <= u16::MAX as usize,
        "port {}: the embedded routers of {jobs} job slots need ports {}-{}, within 1-65535",
        plan.port,
        plan.port,
        plan.port as usize + jobs - 1
    );
    if args.status {
        print!("{}", state::status_table(&runs, &dirs)?);
        return Ok(());
    }
    std::fs::create_dir_all(&dirs.results).with_context(|| format!("creating {}", dirs.results.display()))?;
    let text = std::fs::read(&args.plan).with_context(|| format!("reading {}", args.plan.display()))?;
    let recorded = record::record_plan(&dirs.results, &args.plan, &text, &plan)?;
    tracing::info!(plan = %recorded.display(), "plan recorded");
    // Every demonstrations file is checked before any run starts.
    for task in &plan.tasks {
        if let Some(d) = plan.demos_for(task)? {
            let demos = Demonstrations::read_npz(&d)?;
            let spec = cemd_actor::envs::make(task)?.spec().clone();
            let problems = crate::demos::fit_problems(&demos, &spec);
            anyhow::ensure!(
                problems.is_empty(),
                "demonstrations {} do not fit `{task}`: {}",
                d.display(),
                problems.join("; ")
            );
        }
    }
    let outcome = execute(&plan, runs, &dirs, jobs, stop)?;
    eprintln!(
        "sweep {}: {} of {} runs done{}{}{}",
        plan.name,
        outcome.done,
        outcome.total,
        if outcome.failed.is_empty() { String::new() } else { format!(", {} failed", outcome.failed.len()) },
        if outcome.elsewhere == 0 {
            String::new()
        } else {
            format!(", {} being trained by another process", outcome.elsewhere)
        },
        if stop.load(Ordering::Relaxed) { " (interrupted: rerun the same command to resume)" } else { "" },
    );
    for (label, error) in &outcome.failed {
        eprintln!("  {label}: {error}");
    }
    anyhow::ensure!(outcome.failed.is_empty(), "{} runs failed (rerun to retry them)", outcome.failed.len());
    anyhow::ensure!(!stop.load(Ordering::Relaxed), "interrupted");
    Ok(())
}

/// What one invocation of the sweep achieved (the workers' shared tally while it runs).
#[derive(Debug, Clone, Default)]
pub struct Outcome {
    pub total: usize,
    pub done: usize,
    pub failed: Vec<(String, String)>,
    /// Runs another process was training when this one reached them.
    pub elsewhere: usize,
}

/// What became of a run a worker took from the queue.
pub enum Taken {
    /// This process trained it (or resumed it) to its end and wrote its results.
    Trained(Box<SweepRunSummary>),
    /// Another sweep finished it after this one queued it.
    DoneElsewhere,
    /// Another process holds its lock: it is being trained there.
    TrainingElsewhere,
}

/// A running run, as the progress display sees it.
struct Active {
    spec: RunSpec,
    work: PathBuf,
    started_at_steps: u64,
}

/// Runs every run that is not done, `jobs` at a time.
pub fn execute(
    plan: &Plan,
    runs: Vec<RunSpec>,
    dirs: &Dirs,
    jobs: usize,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<Outcome> {
    let total = runs.len();
    let mut queue = VecDeque::new();
    let mut done = 0;
    for spec in runs {
        if matches!(state::status(&spec, dirs)?, RunStatus::Done(_)) {
            done += 1;
        } else {
            queue.push_back(spec);
        }
    }
    let remaining_steps: u64 = queue.iter().map(|r| r.config.total_env_steps).sum();
    let queue = Arc::new(Mutex::new(queue));
    let active: Arc<Mutex<Vec<Option<Active>>>> = Arc::new(Mutex::new((0..jobs).map(|_| None).collect()));
    let outcome = Arc::new(Mutex::new(Outcome { total, done, ..Outcome::default() }));

    let multi = indicatif::MultiProgress::new();
    if std::env::var_os("CEMD_NO_PROGRESS").is_some() {
        multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let top = multi.add(indicatif::ProgressBar::new(total as u64));
    top.set_style(
        indicatif::ProgressStyle::with_template("{prefix} {bar:20} {pos}/{len} runs {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    top.set_prefix(format!("sweep {}", plan.name));
    top.set_position(done as u64);
    let slots: Vec<indicatif::ProgressBar> = (0..jobs)
        .map(|_| {
            let bar = multi.add(indicatif::ProgressBar::new(1));
            bar.set_style(
                indicatif::ProgressStyle::with_template("  {prefix:32} {bar:20} {pos}/{len} env steps {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar
        })
        .collect();

    let started = Instant::now();
    let workers: Vec<_> = (0..jobs)
        .map(|slot| {
            let (queue, active, outcome, stop) =
                (queue.clone(), active.clone(), outcome.clone(), stop.clone());
            let (dirs, plan) = (dirs.clone(), plan.clone());
            std::thread::spawn(move || loop {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                let Some(mut spec) = queue.lock().ok().and_then(|mut q| q.pop_front()) else { return };
                spec.config.router = format!("tcp/127.0.0.1:{}", plan.port as usize + slot);
                let work = dirs.work_of(&spec);
                let at = state::env_steps_of(&work);
                if let Ok(mut a) = active.lock() {
                    a[slot] = Some(Active { spec: spec.clone(), work: work.clone(), started_at_steps: at });
                }
                let result = run_one(&plan, &spec, &dirs, &stop);
                if let Ok(mut a) = active.lock() {
                    a[slot] = None;
                }
                match result {
                    Ok(Taken::DoneElsewhere) => {
                        if let Ok(mut o) = outcome.lock() {
                            o.done += 1;
                        }
                        eprintln!("skipped: {} (another sweep finished it)", spec.label());
                    }
                    Ok(Taken::TrainingElsewhere) => {
                        eprintln!("skipped: {} (another process is training it)", spec.label());
                        if let Ok(mut o) = outcome.lock() {
                            o.elsewhere += 1;
                        }
                    }
                    Ok(Taken::Trained(summary)) => {
                        if let Ok(mut o) = outcome.lock() {
                            o.done += 1;
                        }
                        eprintln!(
                            "done: {} (return {:.1} ± {:.1}{})",
                            spec.label(),
                            summary.final_return,
                            summary.final_return_std,
                            summary.final_emd.map(|e| format!(", EMD {e:.3}")).unwrap_or_default()
                        );
                    }
                    Err(_) if stop.load(Ordering::Relaxed) => return,
                    Err(e) => {
                        let message = format!("{e:#}");
                        eprintln!("failed: {}: {message}", spec.label());
                        let _ = std::fs::create_dir_all(&work);
                        let _ = std::fs::write(work.join("failed.txt"), &message);
                        if let Ok(mut o) = outcome.lock() {
                            o.failed.push((spec.label(), message));
                        }
                    }
                }
            })
        })
        .collect();

    // The display: each slot's run, read from its run directory (metrics rows, one per evaluation).
    let mut progressed_before: u64 = 0;
    while workers.iter().any(|w| !w.is_finished()) {
        std::thread::sleep(Duration::from_millis(500));
        let mut progressed_now = 0;
        if let Ok(a) = active.lock() {
            for (slot, entry) in a.iter().enumerate() {
                let bar = &slots[slot];
                match entry {
                    Some(run) => {
                        let row = state::last_row(&run.work.join("metrics.csv"));
                        let steps = row.as_ref().map_or(run.started_at_steps, |r| r.env_steps);
                        progressed_now += steps.saturating_sub(run.started_at_steps);
                        bar.set_prefix(run.spec.label());
                        bar.set_length(run.spec.config.total_env_steps);
                        bar.set_position(steps);
                        bar.set_message(row.map_or_else(String::new, |r| {
                            format!("{:.0} updates/s, return {:.1}", r.updates_per_s, r.eval_return)
                        }));
                    }
                    None => {
                        bar.set_prefix("(idle)");
                        bar.set_position(0);
                        bar.set_message("");
                    }
                }
            }
        }
        progressed_before = progressed_before.max(progressed_now);
        let n = outcome.lock().map(|o| o.done).unwrap_or(0);
        top.set_position(n as u64);
        let rate = progressed_before as f64 / started.elapsed().as_secs_f64().max(1.0);
        let left = remaining_steps.saturating_sub(progressed_before);
        top.set_message(if rate > 0.0 {
            format!("ETA {} ({:.0} env steps/s over all jobs)", format_duration(left as f64 / rate), rate)
        } else {
            String::new()
        });
    }
    for w in workers {
        let _ = w.join();
    }
    top.finish_and_clear();
    for s in &slots {
        s.finish_and_clear();
    }
    let outcome = outcome.lock().map(|o| o.clone()).unwrap_or_default();
    Ok(outcome)
}

fn format_duration(s: f64) -> String {
    let s = s.max(0.0) as u64;
    format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
}

/// Trains (or resumes) one run to its end, evaluates its final policy and writes its results,
/// unless another process holds the run or has finished it.
pub fn run_one(plan: &Plan, spec: &RunSpec, dirs: &Dirs, stop: &AtomicBool) -> anyhow::Result<Taken> {
    let work = dirs.work_of(spec);
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let Some(_lock) = RunLock::try_acquire(&work)? else { return Ok(Taken::TrainingElsewhere) };
    // Checked under the lock: a sweep that queued this run before another finished it.
    if dirs.results_of(spec).join("summary.json").is_file() {
        return Ok(Taken::DoneElsewhere);
    }
    let _ = std::fs::remove_file(work.join("failed.txt"));
    let mut config = spec.config.clone();
    config.run_dir = work.clone();
    config.resume = !matches!(cemd_learner::resume::state(&work)?, cemd_learner::resume::RunState::Fresh);
    let trained = up(&config, stop, false).with_context(|| format!("training {}", spec.label()))?;

    let final_report = final_evaluation(plan, &config, &work)?;
    let expert_return = match &config.demos {
        Some(d) => mean_episode_return(&Demonstrations::read_npz(d)?),
        None => None,
    };
    let summary = SweepRunSummary {
        plan: plan.name.clone(),
        run: config.run.clone(),
        task: spec.task.clone(),
        method: spec.method.clone(),
        seed: spec.seed,
        env_steps: trained.env_steps,
        updates: trained.updates,
        final_return: final_report.mean_return,
        final_return_std: final_report.std_return,
        final_episodes: final_report.episodes,
        final_progress: final_report.mean_progress,
        final_emd: final_report.mean_emd,
        final_rg_minus_rub: final_report.mean_rg_minus_rub,
        expert_return,
        last_eval_return: trained.final_eval.as_ref().map(|e| e.mean_return),
        train_wall_s: trained.wall_s,
        updates_per_s: trained.updates_per_s,
        demos: config.demos.clone(),
        restarts: trained.restarts.clone(),
    };
    let out = dirs.results_of(spec);
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let metrics = std::fs::read(work.join("metrics.csv")).context("reading the run's metrics.csv")?;
    cemd_proto::durable::write_atomic(&out.join("metrics.csv"), &metrics)?;
    // The record states what the run used: the task's settings where the plan left them unset.
    let mut recorded = config.for_task(cemd_actor::envs::make(&config.env)?.spec());
    recorded.run_dir = PathBuf::from(&spec.rel_dir);
    recorded.resume = false;
    // The learner's seed is the run's, and the loss weights those of its variant.
    recorded.learner = cemd_learner::LearnerConfig { seed: config.seed, ..config.learner.recorded() };
    cemd_proto::durable::write_atomic(&out.join("config.toml"), toml::to_string(&recorded)?.as_bytes())?;
    cemd_proto::durable::write_atomic(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    Ok(Taken::Trained(Box::new(summary)))
}

/// The final policy on `final_episodes` deterministic episodes, with the true EMD where the run has
/// demonstrations. Its episodes are seeded apart from the training evaluations'.
fn final_evaluation(
    plan: &Plan,
    config: &crate::config::UpConfig,
    work: &Path,
) -> anyhow::Result<EvalReport> {
    let policy = crate::demos::load_policy(&work.join("policy.safetensors"))?;
    let mut env = cemd_actor::envs::make(&config.env)?;
    let horizon = env.spec().horizon;
    let learner = config.learner_config(horizon);
    let scoring = match &config.demos {
        Some(d) => Some(ExpertScoring {
            expert: Arc::new(ExpertSet::build(&Demonstrations::read_npz(d)?, &config.expert, config.seed)?),
            reward: learner.service.reward.clone(),
        }),
        None => None,
    };
    evaluate(
        env.as_mut(),
        &policy,
        plan.final_episodes,
        derive_seed(config.seed, 0xF1A1, 5),
        0.0,
        scoring.as_ref(),
    )
}

/// The mean per-episode return the demonstrations recorded, if they hold rewards.
pub fn mean_episode_return(demos: &Demonstrations) -> Option<f64> {
    let rewards = demos.rewards.as_ref()?;
    let n = demos.num_episodes();
    let total: f64 = (0..n).map(|e| demos.episode_range(e).map(|i| rewards[i] as f64).sum::<f64>()).sum();
    (n > 0).then(|| total / n as f64)
}
