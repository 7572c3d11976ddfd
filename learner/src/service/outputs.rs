//! The run's outputs: a row of `metrics.csv` (and TensorBoard) and the learning curves at every
//! evaluation, the metrics records on the wire, the policy files, the summary of a finished run,
//! and the progress bar.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use cemd_fabric::Outbox;
use cemd_proto::keys::Component;
use cemd_proto::messages::metrics;
use cemd_reward_server::ScaleSummary;
use serde::{Deserialize, Serialize};

use super::LOG_TARGET;
use crate::evaluation::EvalReport;
use crate::run_dir::{Row, RunDir};
use crate::{RewardSource, UpdateMetrics};

/// How often a `progress` record goes on the wire.
const PROGRESS_EVERY: Duration = Duration::from_secs(1);

/// What a finished run reports (also `<run_dir>/summary.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
    pub updates_per_s: f64,
    pub final_eval: Option<EvalReport>,
    pub malformed: u64,
    /// Batches refused by a plausibility rule (`cemd_proto::plausible`).
    #[serde(default)]
    pub implausible: u64,
    /// Updates (or actor steps) whose loss or gradient was not finite or exploded: skipped.
    #[serde(default)]
    pub skipped_updates: u64,
    /// The policy at the end of the run.
    pub policy_path: PathBuf,
    /// The best evaluated policy by the run's own criterion (see [`selection_score`]), and when.
    pub best_policy_path: Option<PathBuf>,
    pub best_eval: Option<EvalReport>,
    pub best_at_env_steps: Option<u64>,
    /// Restarts of each component during the run (the launcher's supervision; empty otherwise).
    #[serde(default)]
    pub restarts: std::collections::BTreeMap<String, u64>,
    /// The longest the learner waited for data since its process started ([`DataWait`](crate::data_wait::DataWait)).
    #[serde(default)]
    pub longest_data_wait_s: f64,
}

impl RunSummary {
    /// The run's chosen policy: the best evaluated one, or the last if none was evaluated.
    pub fn selected_policy(&self) -> &std::path::Path {
        self.best_policy_path.as_deref().unwrap_or(&self.policy_path)
    }
}

/// Model selection without peeking at what the run must not know: an expert (env reward) is
/// selected by its evaluation return. An imitator is not selected at all: its policy is the last
/// one. It must not see the environment's return, and neither of its own signals picks well
/// (BENCHMARKS.md, quickstart): the true EMD compares each episode's own state distribution with
/// the demonstrations whatever its length, so one that fell after 680 of 1000 steps scored as well
/// as one that held all 1000; its return in its own reward `r_g` (`eval_imitation_return`) varies
/// more with where in the demonstrations' states a policy sits than with how long it holds, and
/// picked a 786-return policy over later 1000s. In 16 of 18 quickstart runs the last policy did at
/// least as well as the selected one, and 3% worse at most in the other two. Higher is better.
pub fn selection_score(source: RewardSource, report: &EvalReport) -> Option<f64> {
    match source {
        RewardSource::Env => Some(report.mean_return),
        RewardSource::Emd => None,
    }
}

/// The summary a finished run left in `run_dir`.
pub fn read_summary(run_dir: &std::path::Path) -> anyhow::Result<RunSummary> {
    let path = run_dir.join("summary.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a run summary", path.display()))
}

/// Where the loop stands at a logged row: its columns beyond the evaluation's and the updates'.
pub(super) struct Standing {
    /// The row's x value: the evaluation's planned env-step count (BC: its zero env steps).
    pub env_steps: u64,
    pub updates: u64,
    pub wall_s: f64,
    pub updates_per_s: f64,
    pub env_steps_per_s: f64,
    pub replay_size: usize,
    pub malformed: u64,
    pub implausible: u64,
    pub skipped_updates: u64,
    pub longest_data_wait_s: f64,
    /// The TD rewards' scale over the row's window, where the stored rewards are the TD ones.
    pub reward_scale: Option<ScaleSummary>,
    pub train_return: Option<f64>,
}

/// The row of one evaluation: where the loop stands, the evaluation, the update metrics.
pub(super) fn evaluation_row(at: &Standing, report: &EvalReport, m: &UpdateMetrics) -> Row {
    let mut row = Row::default();
    row.set("env_steps", at.env_steps as f64)
        .set("updates", at.updates as f64)
        .set("wall_s", at.wall_s)
        .set("updates_per_s", at.updates_per_s)
        .set("env_steps_per_s", at.env_steps_per_s)
        .set("replay_size", at.replay_size as f64)
        .set("eval_return", report.mean_return)
        .set("eval_return_std", report.std_return)
        .set("eval_progress", report.mean_progress)
        .set("malformed", at.malformed as f64)
        .set("implausible", at.implausible as f64)
        .set("skipped_updates", at.skipped_updates as f64)
        .set("longest_data_wait_s", at.longest_data_wait_s);
    let optional = [
        ("critic_loss_g", m.loss_g),
        ("critic_loss_ub", m.loss_ub),
        ("critic_loss_lb", m.loss_lb),
        ("actor_loss", m.actor_loss),
        ("mean_q", m.mean_q),
        ("mean_lb_violation", m.lb_gap),
        ("bc_error", m.bc_error),
        ("entropy", m.entropy),
        ("temperature", m.temperature),
    ];
    for (column, value) in optional {
        if let Some(v) = value {
            row.set(column, v as f64);
        }
    }
    if let Some(v) = report.mean_emd {
        row.set("eval_emd", v);
    }
    if let Some(v) = report.mean_rg_minus_rub {
        row.set("eval_rg_minus_rub", v);
    }
    if let Some(v) = report.mean_imitation_return {
        row.set("eval_imitation_return", v);
    }
    if let Some(s) = &at.reward_scale {
        row.set("reward_mean", s.mean)
            .set("reward_p10", s.p10)
            .set("reward_p50", s.p50)
            .set("reward_p90", s.p90);
    }
    if let Some(r) = at.train_return {
        row.set("train_return", r);
    }
    row
}

/// Where the run's outputs go: the run directory, the learner's metrics key, the progress bar.
pub(super) struct Outputs {
    pub run_dir: RunDir,
    metrics: Outbox,
    last_progress: Instant,
    /// Since when, from which env steps and updates, a row's rates are measured.
    window: (Instant, u64, u64),
    bar: indicatif::ProgressBar,
    /// Where the bar ends (the run's clock's end).
    total: u64,
}

impl Outputs {
    pub fn new(run_dir: RunDir, metrics: Outbox, total: u64, env_steps: u64, updates: u64) -> Self {
        let last_progress = Instant::now();
        let window = (Instant::now(), env_steps, updates);
        let bar = indicatif::ProgressBar::new(total);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} env steps {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        if std::env::var_os("CEMD_NO_PROGRESS").is_some() {
            bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        Outputs { run_dir, metrics, last_progress, window, bar, total }
    }

    /// Moves the progress bar to the run's clock.
    pub fn show_position(&self, clock: u64) {
        self.bar.set_position(clock.min(self.total));
    }

    /// Updates and env steps per second since the window started.
    pub fn window_rates(&self, env_steps: u64, updates: u64) -> (f64, f64) {
        let (t0, steps0, updates0) = self.window;
        let dt = t0.elapsed().as_secs_f64().max(1e-9);
        ((updates - updates0) as f64 / dt, (env_steps - steps0) as f64 / dt)
    }

    /// The next row's rates are measured from here.
    pub fn restart_window(&mut self, env_steps: u64, updates: u64) {
        self.window = (Instant::now(), env_steps, updates);
    }

    /// Appends a row to `metrics.csv` and TensorBoard.
    pub fn log(&mut self, row: Row) -> std::io::Result<()> {
        self.run_dir.log(row)
    }

    /// Redraws the learning curves; a failure to draw is logged, and the run goes on.
    pub fn plot(&self, title: &str) {
        if let Err(e) = self.run_dir.plot(title) {
            tracing::warn!(target: LOG_TARGET, error = %e, "could not draw the learning curves");
        }
    }

    /// Shows an evaluation's return and true EMD beside the progress bar.
    pub fn show_evaluation(&self, report: &EvalReport) {
        self.bar.set_message(format!(
            "return {:.1} emd {}",
            report.mean_return,
            report.mean_emd.map(|e| format!("{e:.3}")).unwrap_or_else(|| "-".into())
        ));
    }

    /// Publishes a record on the learner's metrics key.
    pub fn publish(&self, record: &serde_json::Value) -> anyhow::Result<()> {
        self.metrics.put_bytes(metrics::encode(Component::Learner, "0", record))?;
        Ok(())
    }

    /// Publishes the `progress` record that `record` makes, at most every [`PROGRESS_EVERY`].
    pub fn publish_progress(&mut self, record: impl FnOnce() -> serde_json::Value) -> anyhow::Result<()> {
        if self.last_progress.elapsed() >= PROGRESS_EVERY {
            self.publish(&record())?;
            self.last_progress = Instant::now();
        }
        Ok(())
    }

    /// Clears the progress bar at the end of the run.
    pub fn finish_bar(&self) {
        self.bar.finish_and_clear();
    }

    /// Writes a finished run's summary into the run directory and on the wire.
    pub fn write_summary(&self, summary: &RunSummary) -> anyhow::Result<()> {
        self.run_dir.write_file("summary.json", serde_json::to_string_pretty(summary)?.as_bytes())?;
        self.publish(&serde_json::json!({"kind": "finished", "summary": summary}))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_expert_is_selected_by_its_return_an_imitator_not_at_all() {
        let report = EvalReport {
            episodes: 5,
            mean_return: 700.0,
            std_return: 0.0,
            mean_steps: 700.0,
            mean_progress: 0.0,
            mean_emd: Some(0.2),
            mean_rg_minus_rub: Some(-0.1),
            mean_imitation_return: Some(1600.0),
        };
        assert_eq!(selection_score(RewardSource::Env, &report), Some(700.0));
        assert_eq!(selection_score(RewardSource::Emd, &report), None);
        let summary = RunSummary {
            env_steps: 1,
            updates: 1,
            wall_s: 1.0,
            updates_per_s: 1.0,
            final_eval: None,
            malformed: 0,
            implausible: 0,
            skipped_updates: 0,
            policy_path: "run/policy.safetensors".into(),
            best_policy_path: None,
            best_eval: None,
            best_at_env_steps: None,
            restarts: Default::default(),
            longest_data_wait_s: 0.0,
        };
        assert_eq!(summary.selected_policy(), std::path::Path::new("run/policy.safetensors"));
        let best = RunSummary { best_policy_path: Some("run/best_policy.safetensors".into()), ..summary };
        assert_eq!(best.selected_policy(), std::path::Path::new("run/best_policy.safetensors"));
    }
}
