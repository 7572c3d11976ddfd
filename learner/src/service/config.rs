//! What the learner process is told: [`ServiceConfig`] (everything that is not a learning
//! hyperparameter), [`RunConfig`] (it and the [`LearnerConfig`], as `<run_dir>/config.toml` holds
//! them) and [`RunArgs`], the `cemd-learner run` command line that resolves into one.

use std::path::PathBuf;

use anyhow::bail;
use cemd_actor::env::EnvSpec;
use cemd_fabric::ZenohArgs;
use cemd_proto::action_bounds::ActionBounds;
use cemd_proto::plausible::PlausibilityConfig;
use cemd_reward_server::{ExpertConfig, RewardConfig};
use serde::{Deserialize, Serialize};

use crate::rate_limiter::RateLimiterConfig;
use crate::{LearnerConfig, RewardSource};

/// Everything about the learner process that is not a learning hyperparameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceConfig {
    /// Run id: the `<run>` of every key expression.
    pub run: String,
    /// Task, for evaluation episodes (must match the actors').
    pub env: String,
    /// Expert demonstrations (NPZ). Required for the `emd` reward source (BC error, true EMD).
    pub demos: Option<PathBuf>,
    /// How the expert set is built from the demonstrations. With the reward mapping, the
    /// demonstrations file and the learner's seed it makes the expert-set fingerprint, which every
    /// rewarded batch must carry: batches of a reward server whose set differs are refused.
    pub expert: ExpertConfig,
    /// Reward mapping (must match the reward server's, see `expert`), for `r_g - r_UB` in
    /// evaluation; `horizon` unset: the task's.
    pub reward: RewardConfig,
    /// Env steps to learn from; the run ends when they are in replay and the updates have caught up.
    pub total_env_steps: u64,
    /// Warm-up, samples per insert and actor slack.
    pub rate: RateLimiterConfig,
    /// Broadcast the policy every this many updates.
    pub broadcast_every: u64,
    /// Evaluate (and log a row) every this many env steps.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Gaussian action noise of the evaluation episodes, times the action bound; 0 (the default)
    /// evaluates the deterministic policy. An expert evaluated under its exploration noise is
    /// selected (and stopped by `stop_at_return`) only for a mastery that small errors do not
    /// undo, which is what an imitator of its demonstrations needs.
    pub eval_noise: f32,
    /// End an expert's run (reward source `env`) as soon as an evaluation's mean return reaches
    /// this, e.g. a task's maximum: TD3 may lose a mastered task again as it trains on. Refused for
    /// the `emd` source, which must not be steered by the environment's return.
    pub stop_at_return: Option<f64>,
    /// Checkpoint every this many updates, besides after every evaluation and at the end (0: only
    /// those).
    pub checkpoint_every: u64,
    /// Where metrics, plots, policy and checkpoints go.
    pub run_dir: PathBuf,
    /// Continue the run of `run_dir` from its checkpoint (`crate::resume`): replay, counters,
    /// evaluation schedule and metrics go on where the checkpoint left them. Refused when the
    /// settings differ from the checkpoint's (except `total_env_steps`, `checkpoint_every`,
    /// `run_dir` and `run`); a finished run is reported and left unchanged.
    pub resume: bool,
    /// Bounds beyond which a batch holds values no actor or reward server makes: it is refused and
    /// counted (`implausible`), never put in replay. The task's action bounds and horizon, and the
    /// EMD rewards' `[0, reward.alpha]`, are checked too.
    pub plausibility: PlausibilityConfig,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            run: "default".into(),
            env: "pendulum-swingup".into(),
            demos: None,
            expert: ExpertConfig::default(),
            reward: RewardConfig::default(),
            total_env_steps: 100_000,
            rate: RateLimiterConfig::default(),
            broadcast_every: 100,
            eval_every: 5000,
            eval_episodes: 10,
            eval_noise: 0.0,
            stop_at_return: None,
            checkpoint_every: 0,
            run_dir: PathBuf::from("runs/default"),
            resume: false,
            plausibility: PlausibilityConfig::default(),
        }
    }
}

/// The learner process's whole configuration, as written to `<run_dir>/config.toml`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    pub learner: LearnerConfig,
    pub service: ServiceConfig,
}

impl RunConfig {
    /// This config for `task`: its horizon as the reward's T and its start steps as
    /// `rate.min_inserts` where the config leaves them unset (a set value wins), and its action box
    /// (always the task's: the actor's outputs must span what the task accepts).
    pub fn for_task(&self, task: &EnvSpec) -> RunConfig {
        let mut c = self.clone();
        c.service.reward = c.service.reward.with_task_horizon(task.horizon);
        c.service.rate = c.service.rate.for_task(&task.name);
        c.learner.action_bounds = ActionBounds::of_task(&task.action_low, &task.action_high);
        c
    }

    /// Refuses settings that cannot run, before anything starts (the launcher calls it too).
    pub fn check(&self) -> anyhow::Result<()> {
        let service = &self.service;
        anyhow::ensure!(service.broadcast_every > 0, "broadcast_every must be at least 1");
        anyhow::ensure!(service.eval_every > 0, "eval_every must be at least 1");
        anyhow::ensure!(
            service.eval_noise.is_finite() && service.eval_noise >= 0.0,
            "eval_noise must be a finite number >= 0, got {}",
            service.eval_noise
        );
        if self.learner.reward_source == RewardSource::Emd {
            service.reward.agent_mass()?;
        }
        service.plausibility.validate().map_err(anyhow::Error::msg)?;
        if service.stop_at_return.is_some() && self.learner.reward_source != RewardSource::Env {
            bail!(
                "stop_at_return is for experts (reward source `env`): an imitator must not be stopped by the env's return"
            );
        }
        Ok(())
    }
}

/// `cemd-learner run`: a [`RunConfig`] (`[learner]` and `[service]`) from a file, shorthand flags
/// and `--set` (`cemd_fabric::settings`), e.g. `--set learner.batch_size=512`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub settings: cemd_fabric::settings::SettingsArgs,
    /// `service.run`.
    #[arg(long)]
    pub run: Option<String>,
    /// `service.env`.
    #[arg(long)]
    pub env: Option<String>,
    /// `service.demos`.
    #[arg(long)]
    pub demos: Option<PathBuf>,
    /// `learner.variant`.
    #[arg(long, value_enum)]
    pub variant: Option<crate::Variant>,
    /// `learner.reward_source`.
    #[arg(long, value_enum)]
    pub reward_source: Option<RewardSource>,
    /// `service.total_env_steps`: env steps to learn from.
    #[arg(long)]
    pub steps: Option<u64>,
    /// `learner.seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// `service.run_dir`.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// `service.resume=true`: resume from `<run_dir>/checkpoint`.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl RunArgs {
    pub fn resolve(&self) -> anyhow::Result<RunConfig> {
        use cemd_fabric::settings::assign;
        let shorthands = [
            self.run.as_ref().map(|v| assign("service.run", v)),
            self.env.as_ref().map(|v| assign("service.env", v)),
            self.demos.as_ref().map(|v| assign("service.demos", v)),
            self.variant.map(|v| assign("learner.variant", v)),
            self.reward_source.map(|v| assign("learner.reward_source", v)),
            self.steps.map(|v| assign("service.total_env_steps", v)),
            self.seed.map(|v| assign("learner.seed", v)),
            self.run_dir.as_ref().map(|v| assign("service.run_dir", v)),
            self.resume.then(|| assign("service.resume", true)),
        ];
        Ok(self.settings.resolve(RunConfig::default(), shorthands.into_iter().flatten().collect())?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_task_sets_t_start_steps_and_action_bounds_unless_the_config_does() {
        let spec = |name: &str| cemd_actor::envs::make(name).unwrap().spec().clone();
        let swingup = RunConfig::default().for_task(&spec("pendulum-swingup"));
        assert_eq!(swingup.service.reward.horizon, Some(250));
        assert_eq!(swingup.service.rate.min_inserts, Some(1_000));
        assert_eq!(swingup.learner.action_bounds, ActionBounds::Symmetric(1.0));
        let hopper = RunConfig::default().for_task(&spec("hopper"));
        assert_eq!(
            (hopper.service.reward.horizon, hopper.service.rate.min_inserts),
            (Some(1000), Some(25_000))
        );
        let mut explicit = RunConfig::default();
        explicit.service.reward.horizon = Some(400);
        explicit.service.rate.min_inserts = Some(5_000);
        let explicit = explicit.for_task(&spec("hopper"));
        assert_eq!(
            (explicit.service.reward.horizon, explicit.service.rate.min_inserts),
            (Some(400), Some(5_000))
        );
        assert!(RunConfig::default().check().is_err(), "an unresolved T cannot run");
        assert!(hopper.check().is_ok());
    }

    #[test]
    fn check_refuses_what_cannot_run_and_names_it() {
        let expert = |service: ServiceConfig| RunConfig {
            learner: LearnerConfig { reward_source: RewardSource::Env, ..Default::default() },
            service,
        };
        assert!(expert(ServiceConfig { stop_at_return: Some(1000.0), ..Default::default() }).check().is_ok());
        let task_t = RewardConfig::default().with_task_horizon(1000);
        let imitator = RunConfig {
            learner: LearnerConfig { reward_source: RewardSource::Emd, ..Default::default() },
            service: ServiceConfig {
                stop_at_return: Some(1000.0),
                reward: task_t.clone(),
                ..Default::default()
            },
        };
        assert!(imitator.check().unwrap_err().to_string().contains("stop_at_return"));
        for noise in [-0.1, f32::NAN] {
            let err = expert(ServiceConfig { eval_noise: noise, ..Default::default() }).check().unwrap_err();
            assert!(err.to_string().contains("eval_noise"), "{err}");
        }
        let err = expert(ServiceConfig { eval_every: 0, ..Default::default() }).check().unwrap_err();
        assert!(err.to_string().contains("eval_every"), "{err}");
        let sharpness = RewardConfig { beta: -1.0, ..task_t };
        let imitator = RunConfig {
            learner: LearnerConfig { reward_source: RewardSource::Emd, ..Default::default() },
            service: ServiceConfig { reward: sharpness, ..Default::default() },
        };
        assert!(imitator.check().unwrap_err().to_string().contains("beta"));
    }
}
