//! The launcher's one config file (`cemd up --config FILE.toml`): the whole run in one place, from
//! which every component's own config is derived, so the pieces cannot disagree.

use std::path::PathBuf;

use cemd_actor::rollout::RolloutConfig;
use cemd_actor::service::ActorConfig;
use cemd_learner::rate_limiter::RateLimiterConfig;
use cemd_learner::service::{RunConfig, ServiceConfig};
use cemd_learner::{LearnerConfig, RewardSource};
use cemd_reward_server::service::ServerConfig;
use cemd_reward_server::{ExpertConfig, RewardConfig};
use serde::{Deserialize, Serialize};

/// A whole cemd run on one machine. Every field has a default (`cemd up --print-config` shows them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UpConfig {
    /// Run id: the `<run>` in every key expression (letters, digits, '-', '_', '.').
    pub run: String,
    /// Task (`cemd-actor envs` lists them) or `mjcf:<path>`.
    pub env: String,
    /// Actor processes.
    pub actors: usize,
    /// Environments per actor process.
    pub envs_per_actor: usize,
    /// Compute threads of the learner (its matmuls); actors and reward server use one each.
    pub learner_threads: usize,
    /// Seed of the run: learner, actors and expert-set selection derive theirs from it.
    pub seed: u64,
    /// Expert demonstrations (NPZ); required unless `learner.reward_source = "env"`.
    pub demos: Option<PathBuf>,
    /// Where the run's files go.
    pub run_dir: PathBuf,
    /// Env steps to learn from.
    pub total_env_steps: u64,
    /// Embed a Zenoh router listening here (set `embedded_router = false` to join an existing one).
    pub router: String,
    pub embedded_router: bool,
    /// Exploration noise of the actors (times the action bound).
    pub exploration_noise: f32,
    /// Steps per published transition batch.
    pub batch_steps: usize,
    /// Broadcast weights every this many updates.
    pub broadcast_every: u64,
    /// Evaluate every this many env steps, over `eval_episodes` deterministic episodes.
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Gaussian action noise of evaluation episodes (times the action bound; 0: deterministic).
    pub eval_noise: f32,
    /// End an expert's run once an evaluation's mean return reaches this (reward source `env` only).
    pub stop_at_return: Option<f64>,
    /// Checkpoint every this many updates, besides after every evaluation and at the end.
    pub checkpoint_every: u64,
    /// Continue the run in `run_dir` from its checkpoint (`cemd up --resume`): counters, replay,
    /// evaluation schedule and metrics go on where it was stopped or killed.
    pub resume: bool,
    /// Dead children are restarted (the learner from its checkpoint); past `max_restarts` deaths
    /// of one child within `window_s` the run fails.
    pub restart: crate::supervisor::RestartPolicy,
    pub learner: LearnerConfig,
    pub rate: RateLimiterConfig,
    pub expert: ExpertConfig,
    pub reward: RewardConfig,
}

impl Default for UpConfig {
    fn default() -> Self {
        UpConfig {
            run: "cemd".into(),
            env: "pendulum-swingup".into(),
            actors: 2,
            envs_per_actor: 1,
            learner_threads: 1,
            seed: 0,
            demos: None,
            run_dir: PathBuf::from("runs/cemd"),
            total_env_steps: 50_000,
            router: cemd_fabric::session::DEFAULT_ROUTER_ENDPOINT.into(),
            embedded_router: true,
            exploration_noise: 0.1,
            batch_steps: 50,
            broadcast_every: 100,
            eval_every: 5000,
            eval_episodes: 10,
            eval_noise: 0.0,
            stop_at_return: None,
            checkpoint_every: 0,
            resume: false,
            restart: Default::default(),
            learner: LearnerConfig::default(),
            rate: RateLimiterConfig::default(),
            expert: ExpertConfig::default(),
            reward: RewardConfig::default(),
        }
    }
}

impl UpConfig {
    pub fn uses_reward_server(&self) -> bool {
        self.learner.reward_source == RewardSource::Emd
    }

    /// The reward mapping with the task's horizon (agent mass is 1/T of the task's T).
    fn reward_for(&self, horizon: usize) -> RewardConfig {
        RewardConfig { horizon, ..self.reward.clone() }
    }

    pub fn learner_config(&self, horizon: usize) -> RunConfig {
        RunConfig {
            learner: LearnerConfig { seed: self.seed, ..self.learner.clone() },
            service: ServiceConfig {
                run: self.run.clone(),
                env: self.env.clone(),
                demos: self.demos.clone(),
                expert: self.expert.clone(),
                reward: self.reward_for(horizon),
                total_env_steps: self.total_env_steps,
                rate: self.rate,
                broadcast_every: self.broadcast_every,
                eval_every: self.eval_every,
                eval_episodes: self.eval_episodes,
                eval_noise: self.eval_noise,
                stop_at_return: self.stop_at_return,
                checkpoint_every: self.checkpoint_every,
                run_dir: self.run_dir.clone(),
                resume: self.resume,
            },
        }
    }

    pub fn server_config(&self, horizon: usize) -> Option<ServerConfig> {
        Some(ServerConfig {
            run: self.run.clone(),
            demos: self.demos.clone()?,
            expert: self.expert.clone(),
            reward: self.reward_for(horizon),
            shard: Default::default(),
            // The learner's evaluation builds the same expert set from the same seed.
            seed: self.seed,
        })
    }

    pub fn actor_config(&self, id: u32) -> ActorConfig {
        ActorConfig {
            run: self.run.clone(),
            id,
            rollout: RolloutConfig {
                env: self.env.clone(),
                num_envs: self.envs_per_actor,
                exploration_noise: self.exploration_noise,
                batch_steps: self.batch_steps,
                seed: cemd_actor::rollout::derive_seed(self.seed, id as u64, 11),
            },
            max_env_steps: 0,
            wait_for_learner: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_config_round_trips_through_toml() {
        let c = UpConfig::default();
        let text = toml::to_string(&c).unwrap();
        assert_eq!(toml::from_str::<UpConfig>(&text).unwrap(), c);
    }

    #[test]
    fn unknown_keys_are_refused_with_their_name() {
        let err = toml::from_str::<UpConfig>("actorz = 3\n").unwrap_err().to_string();
        assert!(err.contains("actorz"), "{err}");
    }

    #[test]
    fn components_agree_on_run_seed_and_horizon() {
        let c = UpConfig { demos: Some("d.npz".into()), seed: 5, ..Default::default() };
        let l = c.learner_config(200);
        let s = c.server_config(200).unwrap();
        assert_eq!((l.service.reward.horizon, s.reward.horizon), (200, 200));
        assert_eq!((l.learner.seed, s.seed), (5, 5));
        assert_eq!(l.service.expert, s.expert);
        assert_ne!(c.actor_config(0).rollout.seed, c.actor_config(1).rollout.seed);
    }
}
