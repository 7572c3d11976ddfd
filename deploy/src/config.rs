//! The launcher's one config file (`cemd up --config FILE.toml`): the whole run in one place, from
//! which every component's own config is derived, so the pieces cannot disagree.
//!
//! Settings that belong to the task are taken from it where the config leaves them unset
//! ([`UpConfig::for_task`]); a value set in the file, a plan or a flag always wins:
//! - `reward.horizon`: the task's horizon T;
//! - `rate.min_inserts`: TD3's start steps, the presets of `cemd_learner::start_steps` (25k
//!   uniform-random steps for the locomotion robots and MJCF robots, 1000 for `inverted-pendulum`
//!   and `pendulum-swingup`).
//!
//! The action box (`learner.action_bounds`) is always the task's.

use std::path::PathBuf;

use cemd_actor::rollout::RolloutConfig;
use cemd_actor::service::ActorConfig;
use cemd_learner::rate_limiter::RateLimiterConfig;
use cemd_learner::service::{RunConfig, ServiceConfig};
use cemd_learner::{LearnerConfig, RewardSource};
use cemd_proto::plausible::PlausibilityConfig;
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
    /// A secured fabric made for this run (`--secure`): a certificate authority, one certificate
    /// and password per role and the router's access control (`deploy/compose/zenoh/router.json5`)
    /// in `<run_dir>/security/`; the router then listens on TLS only (`router`'s `tcp/` becomes
    /// `tls/`).
    pub secure: bool,
    /// The fabric's Zenoh configs from files (`--zenoh-config DIR`): `DIR/router.json5` for the
    /// embedded router and `DIR/<role>.json5` for the learner, reward-server and actors (what
    /// `deploy/compose/certs.sh OUTDIR` writes in `OUTDIR/local/`).
    pub zenoh_configs: Option<PathBuf>,
    /// Exploration noise of the actors (times each action dimension's half range).
    pub exploration_noise: f32,
    /// Steps per published transition batch.
    pub batch_steps: usize,
    /// Broadcast weights every this many updates.
    pub broadcast_every: u64,
    /// Evaluate every this many env steps, over `eval_episodes` deterministic episodes.
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Gaussian action noise of evaluation episodes (times each action dimension's half range; 0:
    /// deterministic).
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
    /// Sample the resident memory of the launcher and every child every this many seconds into
    /// `<run_dir>/rss.csv` (0: off), for soak runs whose memory must stay flat.
    pub rss_every_s: f64,
    pub learner: LearnerConfig,
    /// The learner's rate limiter; `min_inserts` (TD3's start steps) unset: the task's preset.
    pub rate: RateLimiterConfig,
    pub expert: ExpertConfig,
    /// The EMD reward; `horizon` unset: the task's.
    pub reward: RewardConfig,
    /// Bounds beyond which a message holds values no component makes (observations, the version
    /// jumps of policies): refused and counted by the learner, the reward server and the actors.
    pub plausibility: PlausibilityConfig,
    /// The reward server drops an open episode no batch continued for this many seconds (its
    /// actor died or restarted).
    pub abandoned_after_s: f64,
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
            secure: false,
            zenoh_configs: None,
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
            rss_every_s: 0.0,
            learner: LearnerConfig::default(),
            rate: RateLimiterConfig::default(),
            expert: ExpertConfig::default(),
            reward: RewardConfig::default(),
            plausibility: PlausibilityConfig::default(),
            abandoned_after_s: cemd_reward_server::service::ABANDONED_AFTER.as_secs_f64(),
        }
    }
}

impl UpConfig {
    /// A CEMD variant: its rewards come from a reward server (the baselines make their own).
    pub fn uses_reward_server(&self) -> bool {
        self.learner.uses_reward_server()
    }

    /// An imitator (any method on the `emd` source): it needs demonstrations.
    pub fn imitates(&self) -> bool {
        self.learner.reward_source == RewardSource::Emd
    }

    /// Actor processes the run starts: none for BC, which takes no environment step.
    pub fn actor_processes(&self) -> usize {
        if self.learner.effective_variant().is_offline() {
            0
        } else {
            self.actors
        }
    }

    /// This config with the task's settings where it leaves them unset (see the module doc): what
    /// `cemd up` runs, writes to `cemd.toml` and prints with `--print-config`.
    pub fn for_task(&self, task: &cemd_actor::env::EnvSpec) -> UpConfig {
        let mut c = self.clone();
        c.reward = self.reward_for(task.horizon);
        c.rate = self.rate.for_task(&task.name);
        c.learner.action_bounds =
            cemd_proto::action_bounds::ActionBounds::of_task(&task.action_low, &task.action_high);
        c
    }

    /// The keys this config leaves to the task, as `key = the task's value` (`--print-config` shows
    /// them as comments: printed as values, they would stay when the file is run with another task).
    pub fn left_to_the_task(&self, task: &cemd_actor::env::EnvSpec) -> Vec<String> {
        let resolved = self.for_task(task);
        let mut keys = Vec::new();
        if let (None, Some(t)) = (self.reward.horizon, resolved.reward.horizon) {
            keys.push(format!("reward.horizon = {t}"));
        }
        if let (None, Some(n)) = (self.rate.min_inserts, resolved.rate.min_inserts) {
            keys.push(format!("rate.min_inserts = {n}"));
        }
        keys
    }

    /// The reward mapping with the task's horizon (agent mass is 1/T of the task's T) unless the
    /// config sets T.
    fn reward_for(&self, horizon: usize) -> RewardConfig {
        self.reward.with_task_horizon(horizon)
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
                rate: self.rate.for_task(&self.env),
                broadcast_every: self.broadcast_every,
                eval_every: self.eval_every,
                eval_episodes: self.eval_episodes,
                eval_noise: self.eval_noise,
                stop_at_return: self.stop_at_return,
                checkpoint_every: self.checkpoint_every,
                run_dir: self.run_dir.clone(),
                resume: self.resume,
                plausibility: self.plausibility.clone(),
            },
        }
    }

    pub fn server_config(&self, horizon: usize) -> Option<ServerConfig> {
        Some(ServerConfig {
            run: self.run.clone(),
            env: Some(self.env.clone()),
            demos: self.demos.clone()?,
            expert: self.expert.clone(),
            reward: self.reward_for(horizon),
            shard: Default::default(),
            // The learner's evaluation builds the same expert set from the same seed.
            seed: self.seed,
            plausibility: self.plausibility.clone(),
            abandoned_after_s: self.abandoned_after_s,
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
            plausibility: self.plausibility.clone(),
            ..ActorConfig::default()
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
        assert_eq!((l.service.reward.horizon, s.reward.horizon), (Some(200), Some(200)));
        assert_eq!(s.env.as_deref(), Some(c.env.as_str()));
        assert_eq!((l.learner.seed, s.seed), (5, 5));
        assert_eq!(l.service.expert, s.expert);
        assert_ne!(c.actor_config(0).rollout.seed, c.actor_config(1).rollout.seed);
    }

    fn spec(task: &str) -> cemd_actor::env::EnvSpec {
        cemd_actor::envs::make(task).unwrap().spec().clone()
    }

    #[test]
    fn the_task_sets_t_and_start_steps_unless_the_config_does() {
        for (task, t, start) in
            [("pendulum-swingup", 250, 1_000), ("inverted-pendulum", 1000, 1_000), ("hopper", 1000, 25_000)]
        {
            let c = UpConfig { env: task.into(), demos: Some("d.npz".into()), ..Default::default() };
            let resolved = c.for_task(&spec(task));
            assert_eq!(
                (resolved.reward.horizon, resolved.rate.min_inserts),
                (Some(t), Some(start)),
                "{task}"
            );
            assert_eq!(c.learner_config(t).service.rate.min_inserts, Some(start), "{task}");
            assert_eq!(c.server_config(t).unwrap().reward.horizon, Some(t), "{task}");
            assert_eq!(
                c.left_to_the_task(&spec(task)),
                vec![format!("reward.horizon = {t}"), format!("rate.min_inserts = {start}")]
            );
        }
        // Set in the file: the value stands, whatever the task.
        let text = "env = \"hopper\"\n[rate]\nmin_inserts = 3000\n[reward]\nhorizon = 400\n";
        let c: UpConfig = toml::from_str(text).unwrap();
        let resolved = c.for_task(&spec("hopper"));
        assert_eq!((resolved.reward.horizon, resolved.rate.min_inserts), (Some(400), Some(3000)));
        assert_eq!(c.learner_config(1000).service.rate.min_inserts, Some(3000));
        assert_eq!(c.learner_config(1000).service.reward.horizon, Some(400));
        assert!(c.left_to_the_task(&spec("hopper")).is_empty());
        // The defaults print without those keys, so a printed file run with another task gets that task's.
        let printed = toml::to_string(&UpConfig::default()).unwrap();
        assert!(!printed.contains("min_inserts") && !printed.contains("horizon"), "{printed}");
    }

    #[test]
    fn the_action_box_is_the_tasks() {
        use cemd_proto::action_bounds::ActionBounds;
        let c = UpConfig { env: "hopper".into(), ..Default::default() }.for_task(&spec("hopper"));
        assert_eq!(c.learner.action_bounds, ActionBounds::Symmetric(1.0));
        let mut offset = spec("hopper");
        (offset.action_low, offset.action_high) = (vec![0.0, -1.0, -1.0], vec![2.0, 1.0, 1.0]);
        let c = UpConfig::default().for_task(&offset);
        assert_eq!(
            c.learner.action_bounds,
            ActionBounds::PerDimension { low: offset.action_low, high: offset.action_high }
        );
    }
}
