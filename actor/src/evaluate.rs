//! Deterministic episodes: evaluation of a policy and recording of demonstrations.

use cemd_proto::demos::{Demonstrations, DemosError};
use cemd_proto::policy::PolicyNet;

use crate::env::Env;
use crate::rollout::{check_policy_fits, derive_seed, select_action, RolloutError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Everything one episode produced, step-major.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    pub observations: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub env_return: f64,
    pub terminated: bool,
    pub progress: f32,
}

impl EpisodeRecord {
    pub fn steps(&self) -> usize {
        self.rewards.len()
    }
}

/// Runs one episode with the policy plus Gaussian action noise of std `noise` times the action
/// bound (0: the deterministic policy), or uniform random actions without a policy (seeded by
/// `seed` too).
pub fn run_episode(
    env: &mut dyn Env,
    policy: Option<&PolicyNet>,
    noise: f32,
    seed: u64,
) -> Result<EpisodeRecord, RolloutError> {
    let spec = env.spec().clone();
    if let Some(net) = policy {
        check_policy_fits(&spec, net)?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 0, 1));
    let mut obs = env.reset(seed);
    let mut action = vec![0.0; spec.act_dim];
    let mut record = EpisodeRecord {
        observations: Vec::with_capacity(spec.horizon * spec.obs_dim),
        actions: Vec::with_capacity(spec.horizon * spec.act_dim),
        rewards: Vec::with_capacity(spec.horizon),
        env_return: 0.0,
        terminated: false,
        progress: 0.0,
    };
    loop {
        select_action(&spec, policy, noise, &obs, &mut rng, &mut action)?;
        let step = env.step(&action)?;
        record.observations.extend_from_slice(&obs);
        record.actions.extend_from_slice(&action);
        record.rewards.push(step.reward);
        record.env_return += step.reward as f64;
        obs = step.observation;
        if step.terminated || step.truncated {
            record.terminated = step.terminated;
            record.progress = env.progress();
            return Ok(record);
        }
    }
}

/// Why demonstrations could not be recorded.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Rollout(#[from] RolloutError),
    #[error(transparent)]
    Demos(#[from] DemosError),
}

/// Records `episodes` deterministic episodes of `policy` as a demonstrations set (with env rewards).
/// Episode `i` is reset with `derive_seed(seed, i, 0)`.
pub fn record_demonstrations(
    env: &mut dyn Env,
    policy: &PolicyNet,
    episodes: usize,
    seed: u64,
) -> Result<(Demonstrations, Vec<EpisodeRecord>), RecordError> {
    let spec = env.spec().clone();
    let mut records = Vec::with_capacity(episodes);
    for i in 0..episodes {
        records.push(run_episode(env, Some(policy), 0.0, derive_seed(seed, i as u64, 0))?);
    }
    let mut ends = Vec::with_capacity(episodes);
    let (mut obs, mut act, mut rew) = (Vec::new(), Vec::new(), Vec::new());
    for r in &records {
        obs.extend_from_slice(&r.observations);
        act.extend_from_slice(&r.actions);
        rew.extend_from_slice(&r.rewards);
        ends.push(rew.len());
    }
    let demos = Demonstrations::new(spec.obs_dim, spec.act_dim, obs, act, ends, Some(rew))?;
    Ok((demos, records))
}
