//! Evaluation of the deterministic policy: return, forward progress and, when demonstrations are
//! given, the paper's true EMD (Table 2) and `r_g - r_UB` (Fig. 2), with the reward server's library.

use std::sync::Arc;

use cemd_actor::env::Env;
use cemd_actor::evaluate::run_episode;
use cemd_actor::rollout::derive_seed;
use cemd_proto::policy::PolicyNet;
use cemd_reward_server::{ExpertSet, RewardConfig, StreamRewarder};
use serde::{Deserialize, Serialize};

/// Means (and the return's spread) over the evaluation episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub episodes: usize,
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_steps: f64,
    pub mean_progress: f64,
    /// Exact EMD between each episode's atoms and the expert set, averaged.
    pub mean_emd: Option<f64>,
    /// Mean over all steps of `r_g - r_UB` (never positive).
    pub mean_rg_minus_rub: Option<f64>,
    /// Mean per-episode sum of the greedy EMD reward `r_g`: the imitator's own objective, which
    /// (unlike the EMD of an episode to the demonstrations) also counts how long it stays close.
    pub mean_imitation_return: Option<f64>,
}

/// The expert side of the scoring.
pub struct ExpertScoring {
    pub expert: Arc<ExpertSet>,
    pub reward: RewardConfig,
}

/// Runs `episodes` episodes, seeded from `seed` (the same episodes at every evaluation), of the
/// deterministic policy or, with `noise` > 0, of the policy plus that Gaussian action noise.
pub fn evaluate(
    env: &mut dyn Env,
    policy: &PolicyNet,
    episodes: usize,
    seed: u64,
    noise: f32,
    scoring: Option<&ExpertScoring>,
) -> anyhow::Result<EvalReport> {
    let mut returns = Vec::with_capacity(episodes);
    let (mut steps, mut progress) = (0.0, 0.0);
    let (mut emd, mut gap, mut gap_steps, mut imitation_return) = (0.0, 0.0, 0usize, 0.0);
    let mut rewarder = match scoring {
        Some(s) => Some(StreamRewarder::new(s.expert.clone(), &s.reward)?),
        None => None,
    };
    for i in 0..episodes {
        let record = run_episode(env, Some(policy), noise, derive_seed(seed, i as u64, 7))?;
        returns.push(record.env_return);
        steps += record.steps() as f64;
        progress += record.progress as f64;
        if let (Some(s), Some(rewarder)) = (scoring, rewarder.as_mut()) {
            emd += s.expert.exact_emd_of_episode(&record.observations, &record.actions, record.steps())?;
            rewarder.reset();
            let (o, a) = (env.spec().obs_dim, env.spec().act_dim);
            for t in 0..record.steps() {
                let r = rewarder
                    .step(&record.observations[t * o..(t + 1) * o], &record.actions[t * a..(t + 1) * a])?;
                gap += r.r_g - r.r_ub;
                imitation_return += r.r_g;
                gap_steps += 1;
            }
        }
    }
    let n = episodes.max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
    Ok(EvalReport {
        episodes,
        mean_return: mean,
        std_return: var.sqrt(),
        mean_steps: steps / n,
        mean_progress: progress / n,
        mean_emd: scoring.map(|_| emd / n),
        mean_rg_minus_rub: scoring.map(|_| gap / gap_steps.max(1) as f64),
        mean_imitation_return: scoring.map(|_| imitation_return / n),
    })
}
