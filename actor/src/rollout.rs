//! The rollout loop: K environments stepped with the latest policy (or uniform random actions before
//! the first policy arrives), each episode's steps cut into in-order batches by an [`EpisodeAdder`].

use cemd_proto::messages::{StreamId, TransitionBatch};
use cemd_proto::policy::{PolicyError, PolicyNet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, StandardNormal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::env::{Env, EnvError, EnvSpec};
use crate::envs;

#[derive(Debug, Error)]
pub enum RolloutError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("policy: {0}")]
    Policy(#[from] PolicyError),
    #[error("rollout config: {0}")]
    Config(String),
}

/// How an actor process explores. Every field has a default; see [`RolloutConfig::default`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RolloutConfig {
    /// Task name from the registry (`cemd-actor envs`) or `mjcf:<path>`.
    pub env: String,
    /// Environments stepped by one process (K).
    pub num_envs: usize,
    /// Exploration noise: Gaussian with this standard deviation, times the action bound (TD3: 0.1).
    /// A SAC policy samples its own distribution instead whenever this is above 0.
    pub exploration_noise: f32,
    /// Most steps per published batch; an episode's last batch may be shorter.
    pub batch_steps: usize,
    /// Seed of this actor's RNG; episode resets derive their seeds from it.
    pub seed: u64,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        RolloutConfig {
            env: "pendulum-swingup".into(),
            num_envs: 1,
            exploration_noise: 0.1,
            batch_steps: 50,
            seed: 0,
        }
    }
}

/// What one finished episode amounted to.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeSummary {
    pub episode: u64,
    pub steps: usize,
    pub env_return: f64,
    pub progress: f32,
    pub terminated: bool,
    pub policy_version: u64,
}

/// Mixes seeds so that nearby (seed, actor, episode) triples give unrelated reset seeds (splitmix64).
pub fn derive_seed(seed: u64, salt_a: u64, salt_b: u64) -> u64 {
    let mut z =
        seed ^ salt_a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt_b.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Cuts one episode's steps into in-order batches (Acme's adder): a batch is emitted when it is full,
/// when the episode ends, or when the policy version changes (so each batch has one version).
pub struct EpisodeAdder {
    batch: TransitionBatch,
    batch_steps: usize,
}

impl EpisodeAdder {
    pub fn new(run: &str, stream: StreamId, spec: &EnvSpec, batch_steps: usize) -> Self {
        let batch = TransitionBatch {
            run: run.to_string(),
            stream,
            first_step: 0,
            policy_version: 0,
            obs_dim: spec.obs_dim as u32,
            act_dim: spec.act_dim as u32,
            observations: Vec::new(),
            actions: Vec::new(),
            next_observations: Vec::new(),
            env_rewards: Vec::new(),
            terminated: false,
            truncated: false,
        };
        EpisodeAdder { batch, batch_steps: batch_steps.max(1) }
    }

    /// Adds one step; returns the batches it completes (at most two: a version change flushes first).
    #[allow(clippy::too_many_arguments)]
    pub fn add(
        &mut self,
        policy_version: u64,
        obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        reward: f32,
        terminated: bool,
        truncated: bool,
        out: &mut Vec<TransitionBatch>,
    ) {
        if !self.batch.env_rewards.is_empty() && self.batch.policy_version != policy_version {
            self.flush(out);
        }
        self.batch.policy_version = policy_version;
        self.batch.observations.extend_from_slice(obs);
        self.batch.actions.extend_from_slice(action);
        self.batch.next_observations.extend_from_slice(next_obs);
        self.batch.env_rewards.push(reward);
        self.batch.terminated = terminated;
        self.batch.truncated = truncated;
        if terminated || truncated || self.batch.env_rewards.len() >= self.batch_steps {
            self.flush(out);
        }
    }

    /// Emits the steps gathered so far, if any, as a (shorter) batch.
    pub fn flush_partial(&mut self, out: &mut Vec<TransitionBatch>) {
        if !self.batch.env_rewards.is_empty() {
            self.flush(out);
        }
    }

    fn flush(&mut self, out: &mut Vec<TransitionBatch>) {
        let b = &self.batch;
        let next = TransitionBatch {
            run: b.run.clone(),
            first_step: b.next_step() as u32,
            observations: Vec::with_capacity(b.observations.len()),
            actions: Vec::with_capacity(b.actions.len()),
            next_observations: Vec::with_capacity(b.next_observations.len()),
            env_rewards: Vec::with_capacity(self.batch_steps),
            terminated: false,
            truncated: false,
            ..*b
        };
        out.push(std::mem::replace(&mut self.batch, next));
    }
}

/// The action a policy takes, plus exploration noise (a SAC policy: a sample of its own
/// distribution), clipped to the bounds; uniform random without a policy.
pub fn select_action(
    spec: &EnvSpec,
    policy: Option<&PolicyNet>,
    noise: f32,
    obs: &[f32],
    rng: &mut ChaCha8Rng,
    out: &mut [f32],
) -> Result<(), RolloutError> {
    match policy {
        None => {
            for (i, a) in out.iter_mut().enumerate() {
                *a = rng.random_range(spec.action_low[i]..=spec.action_high[i]);
            }
        }
        // A SAC policy explores by sampling its own distribution (`noise` > 0 only switches it on).
        Some(net) if net.is_stochastic() && noise > 0.0 => {
            let eps: Vec<f32> = (0..out.len()).map(|_| StandardNormal.sample(rng)).collect();
            net.sample(obs, &eps, out)?;
            for (i, a) in out.iter_mut().enumerate() {
                *a = a.clamp(spec.action_low[i], spec.action_high[i]);
            }
        }
        Some(net) => {
            net.act(obs, out)?;
            for (i, a) in out.iter_mut().enumerate() {
                if noise > 0.0 {
                    let scale = 0.5 * (spec.action_high[i] - spec.action_low[i]);
                    // Normal::new only fails for a negative or NaN deviation, refused by Rollout::new.
                    let gaussian = Normal::new(0.0, noise * scale).expect("non-negative noise scale");
                    *a += gaussian.sample(rng);
                }
                *a = a.clamp(spec.action_low[i], spec.action_high[i]);
            }
        }
    }
    Ok(())
}

/// Checks that a policy fits an environment's observation and action sizes.
pub fn check_policy_fits(spec: &EnvSpec, policy: &PolicyNet) -> Result<(), RolloutError> {
    Ok(policy.check_fits(spec.obs_dim, spec.act_dim)?)
}

struct EnvSlot {
    env: Box<dyn Env>,
    obs: Vec<f32>,
    adder: EpisodeAdder,
    episode: u64,
    env_return: f64,
    steps: usize,
}

/// K environments of one actor process and the episodes running in them.
pub struct Rollout {
    config: RolloutConfig,
    run: String,
    actor: u32,
    incarnation: u64,
    slots: Vec<EnvSlot>,
    next_episode: u64,
    rng: ChaCha8Rng,
    action: Vec<f32>,
    /// Steps whose policy action was not finite, taken at random instead.
    nonfinite_actions: u64,
}

impl Rollout {
    pub fn new(config: RolloutConfig, run: &str, actor: u32, incarnation: u64) -> Result<Self, RolloutError> {
        if config.num_envs == 0 {
            return Err(RolloutError::Config("num_envs must be at least 1".into()));
        }
        if !(config.exploration_noise >= 0.0 && config.exploration_noise.is_finite()) {
            return Err(RolloutError::Config(format!(
                "exploration_noise must be finite and >= 0, got {}",
                config.exploration_noise
            )));
        }
        let rng = ChaCha8Rng::seed_from_u64(derive_seed(config.seed, actor as u64, u64::MAX));
        let mut rollout = Rollout {
            run: run.to_string(),
            actor,
            incarnation,
            slots: Vec::with_capacity(config.num_envs),
            next_episode: 0,
            rng,
            action: Vec::new(),
            nonfinite_actions: 0,
            config,
        };
        for i in 0..rollout.config.num_envs {
            let env = envs::make(&rollout.config.env)?;
            let adder = EpisodeAdder::new(run, StreamId { actor, incarnation, episode: 0 }, env.spec(), 1);
            rollout.slots.push(EnvSlot {
                env,
                obs: Vec::new(),
                adder,
                episode: 0,
                env_return: 0.0,
                steps: 0,
            });
            rollout.begin_episode(i);
        }
        rollout.action = vec![0.0; rollout.spec().act_dim];
        Ok(rollout)
    }

    pub fn spec(&self) -> &EnvSpec {
        self.slots[0].env.spec()
    }

    /// Steps so far whose policy gave a non-finite action, each taken at random instead.
    pub fn nonfinite_actions(&self) -> u64 {
        self.nonfinite_actions
    }

    /// Resets environment `i` into a fresh episode with its own derived seed.
    fn begin_episode(&mut self, i: usize) {
        let episode = self.next_episode;
        self.next_episode += 1;
        let slot = &mut self.slots[i];
        slot.obs = slot.env.reset(derive_seed(self.config.seed, self.actor as u64, episode));
        let stream = StreamId { actor: self.actor, incarnation: self.incarnation, episode };
        slot.adder = EpisodeAdder::new(&self.run, stream, slot.env.spec(), self.config.batch_steps);
        slot.episode = episode;
        slot.env_return = 0.0;
        slot.steps = 0;
    }

    /// Emits every episode's pending steps now (an actor that pauses must not sit on steps the
    /// learner is waiting for).
    pub fn flush_partial(&mut self, batches: &mut Vec<TransitionBatch>) {
        for slot in &mut self.slots {
            slot.adder.flush_partial(batches);
        }
    }

    /// Steps every environment once. Completed batches go to `batches` in per-episode order; episodes
    /// that ended go to `finished` and their environments start the next episode.
    pub fn step_all(
        &mut self,
        policy: Option<&PolicyNet>,
        policy_version: u64,
        batches: &mut Vec<TransitionBatch>,
        finished: &mut Vec<EpisodeSummary>,
    ) -> Result<(), RolloutError> {
        if let Some(net) = policy {
            check_policy_fits(self.spec(), net)?;
        }
        for i in 0..self.slots.len() {
            let slot = &mut self.slots[i];
            let spec = slot.env.spec();
            select_action(
                spec,
                policy,
                self.config.exploration_noise,
                &slot.obs,
                &mut self.rng,
                &mut self.action,
            )?;
            if policy.is_some() && self.action.iter().any(|a| !a.is_finite()) {
                // Finite weights can still overflow to a non-finite action (a forged or broken
                // policy: the learner's guard keeps real ones far from it). The step is taken at
                // random and counted, rather than ending the actor.
                select_action(spec, None, 0.0, &slot.obs, &mut self.rng, &mut self.action)?;
                self.nonfinite_actions += 1;
            }
            let step = slot.env.step(&self.action)?;
            slot.adder.add(
                policy_version,
                &slot.obs,
                &self.action,
                &step.observation,
                step.reward,
                step.terminated,
                step.truncated,
                batches,
            );
            slot.env_return += step.reward as f64;
            slot.steps += 1;
            slot.obs = step.observation;
            if step.terminated || step.truncated {
                finished.push(EpisodeSummary {
                    episode: slot.episode,
                    steps: slot.steps,
                    env_return: slot.env_return,
                    progress: slot.env.progress(),
                    terminated: step.terminated,
                    policy_version,
                });
                self.begin_episode(i);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cemd_proto::action_bounds::ActionBox;
    use cemd_proto::policy::{PolicyKind, PolicySpec, TanhGaussian};

    /// A SAC policy of the task's shape with fixed weights and a wide std.
    fn gaussian_policy(spec: &EnvSpec) -> PolicyNet {
        let bounds = ActionBox::new(spec.action_low.clone(), spec.action_high.clone()).unwrap();
        let head = TanhGaussian { log_std_min: -1.0, log_std_max: 0.5 };
        let shape =
            PolicySpec::with_box(spec.obs_dim, vec![3], &bounds).with_kind(PolicyKind::TanhGaussian(head));
        let layers = shape
            .layer_dims()
            .iter()
            .map(|&(i, o)| ((0..i * o).map(|k| (k % 5) as f32 * 0.1 - 0.2).collect(), vec![0.05; o]))
            .collect();
        PolicyNet::from_layers(shape, layers).unwrap()
    }

    #[test]
    fn a_sac_policy_explores_by_sampling_and_evaluates_on_its_mean() {
        let env = envs::make("hopper").unwrap();
        let spec = env.spec().clone();
        let net = gaussian_policy(&spec);
        let obs = vec![0.3; spec.obs_dim];
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut mean = vec![0.0; spec.act_dim];
        net.act(&obs, &mut mean).unwrap();
        let mut greedy = vec![0.0; spec.act_dim];
        select_action(&spec, Some(&net), 0.0, &obs, &mut rng, &mut greedy).unwrap();
        assert_eq!(greedy, mean, "no exploration: the squashed mean");
        let mut samples = Vec::new();
        for _ in 0..200 {
            let mut a = vec![0.0; spec.act_dim];
            select_action(&spec, Some(&net), 0.1, &obs, &mut rng, &mut a).unwrap();
            for (i, v) in a.iter().enumerate() {
                assert!((spec.action_low[i]..=spec.action_high[i]).contains(v), "dim {i}: {v}");
            }
            samples.push(a);
        }
        // The samples spread around the mean by the policy's own std (at least e^-1 before the
        // squash), not by the 0.1 of TD3's exploration noise.
        let spread = samples.iter().map(|a| (a[0] - mean[0]).powi(2)).sum::<f32>() / 200.0;
        assert!(spread.sqrt() > 0.2, "sampled actions spread {} around the mean", spread.sqrt());
    }
}
