//! Offline scoring: one rollout episode against the expert set (the `score` command).

use std::sync::Arc;

use cemd_proto::demos::{Demonstrations, Scalar};
use serde::{Deserialize, Serialize};

use crate::{ExpertConfig, ExpertSet, RewardConfig, RewardError, StreamRewarder};

/// Everything the `score` command needs besides its two files.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScoreConfig {
    /// How the demonstrations become the expert set.
    pub expert: ExpertConfig,
    /// Coupling and reward constants.
    pub reward: RewardConfig,
    /// Seed of the episode shuffle and the subsampling offsets.
    pub seed: u64,
}

/// Per-step costs and rewards of the rollout's first episode, and its two EMDs.
/// The JSON form has exactly these keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreReport {
    /// Greedy coupling cost `e_g` of every step.
    pub greedy_cost: Vec<f64>,
    /// Lower-bound cost `e_LB` of every step.
    pub lb_cost: Vec<f64>,
    /// Greedy reward of every step.
    pub r_g: Vec<f64>,
    /// Upper-bound reward of every step.
    pub r_ub: Vec<f64>,
    /// Sum of `greedy_cost`: the greedy EMD of the episode.
    pub emd_greedy: f64,
    /// Exact EMD of the whole (not subsampled) episode against the expert set.
    pub emd_exact: f64,
}

/// Scores the first episode of `rollout` against the expert set built from `demos`.
pub fn score<T: Scalar>(
    demos: &Demonstrations<T>,
    rollout: &Demonstrations<T>,
    config: &ScoreConfig,
) -> Result<ScoreReport, RewardError> {
    let experts = Arc::new(ExpertSet::build(demos, &config.expert, config.seed)?);
    score_with(&experts, rollout, &config.reward)
}

/// Scores the first episode of `rollout` against an already built expert set.
pub fn score_with<T: Scalar>(
    experts: &Arc<ExpertSet>,
    rollout: &Demonstrations<T>,
    reward: &RewardConfig,
) -> Result<ScoreReport, RewardError> {
    if (rollout.obs_dim, rollout.act_dim) != (experts.obs_dim(), experts.act_dim()) {
        return Err(RewardError::Config(format!(
            "rollout has obs_dim {} and act_dim {}, the demonstrations {} and {}",
            rollout.obs_dim,
            rollout.act_dim,
            experts.obs_dim(),
            experts.act_dim()
        )));
    }
    let mut stream = StreamRewarder::new(Arc::clone(experts), reward)?;
    let steps = rollout.episode_range(0);
    let horizon = reward.horizon()?;
    if steps.len() > horizon {
        tracing::warn!(steps = steps.len(), horizon, "episode is longer than the horizon");
    }
    let mut report = ScoreReport {
        greedy_cost: Vec::with_capacity(steps.len()),
        lb_cost: Vec::with_capacity(steps.len()),
        r_g: Vec::with_capacity(steps.len()),
        r_ub: Vec::with_capacity(steps.len()),
        emd_greedy: 0.0,
        emd_exact: 0.0,
    };
    for t in steps.clone() {
        let r = stream.step(rollout.observation(t), rollout.action(t))?;
        report.greedy_cost.push(r.greedy_cost);
        report.lb_cost.push(r.lb_cost);
        report.r_g.push(r.r_g);
        report.r_ub.push(r.r_ub);
    }
    report.emd_greedy = report.greedy_cost.iter().sum();
    let obs = &rollout.observations[steps.start * rollout.obs_dim..steps.end * rollout.obs_dim];
    let actions = &rollout.actions[steps.start * rollout.act_dim..steps.end * rollout.act_dim];
    report.emd_exact = experts.exact_emd_of_episode(obs, actions, steps.len())?;
    tracing::info!(
        steps = steps.len(),
        expert_atoms = experts.len(),
        emd_greedy = report.emd_greedy,
        emd_exact = report.emd_exact,
        overflow_steps = stream.overflow_steps(),
        "scored"
    );
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn score_of_a_rollout_equal_to_the_expert_atoms() {
        // Subsample 1, rollout = the one demo episode: exact EMD 0, greedy costs 0 with exact mass.
        let obs: Vec<f32> = (0..20).map(|t| (t as f32 * 0.37).sin()).collect();
        let act: Vec<f32> = (0..10).map(|t| (t as f32 * 0.11).cos()).collect();
        let demos = Demonstrations::new(2, 1, obs, act, vec![10], None).unwrap();
        let mut config = ScoreConfig::default();
        config.expert.subsample = 1;
        config.reward.horizon = Some(10);
        config.reward.mass_epsilon = 0.0;
        let report = score(&demos, &demos, &config).unwrap();
        assert_eq!(report.greedy_cost.len(), 10);
        assert!(report.emd_exact.abs() < 1e-12);
        assert!(report.emd_greedy.abs() < 1e-12);
        assert!(report.r_g.iter().all(|&r| (r - 5.0).abs() < 1e-9));
        for (g, lb) in report.greedy_cost.iter().zip(&report.lb_cost) {
            assert!(lb <= g);
        }
        assert!(report.emd_exact <= report.emd_greedy + 1e-12);
    }

    #[test]
    fn exact_emd_never_exceeds_the_greedy_emd_of_a_full_horizon() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        for case in 0..40 {
            let (obs_dim, act_dim) = (rng.random_range(1..6), rng.random_range(0..3));
            let steps = rng.random_range(10..80);
            let values = |rng: &mut rand_chacha::ChaCha8Rng, n: usize| {
                (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<_>>()
            };
            let demos = Demonstrations::new(
                obs_dim,
                act_dim,
                values(&mut rng, steps * obs_dim),
                values(&mut rng, steps * act_dim),
                vec![steps],
                None,
            )
            .unwrap();
            let horizon = rng.random_range(5..60);
            let rollout = Demonstrations::new(
                obs_dim,
                act_dim,
                values(&mut rng, horizon * obs_dim),
                values(&mut rng, horizon * act_dim),
                vec![horizon],
                None,
            )
            .unwrap();
            let mut config = ScoreConfig { seed: case, ..Default::default() };
            config.expert.subsample = rng.random_range(1..4);
            config.reward.horizon = Some(horizon);
            config.reward.mass_epsilon = 0.0;
            let report = score(&demos, &rollout, &config).unwrap();
            assert!(report.emd_exact <= report.emd_greedy + 1e-9, "case {case}: {report:?}");
            for (g, lb) in report.greedy_cost.iter().zip(&report.lb_cost) {
                assert!(lb <= g);
            }
            for (rg, rub) in report.r_g.iter().zip(&report.r_ub) {
                assert!(rg <= rub);
            }
        }
    }

    #[test]
    fn mismatched_dimensions_are_refused() {
        let a = Demonstrations::new(1, 1, vec![0.0, 1.0], vec![0.0, 1.0], vec![2], None).unwrap();
        let b = Demonstrations::new(2, 0, vec![0.0, 1.0], vec![], vec![1], None).unwrap();
        assert!(matches!(score(&a, &b, &ScoreConfig::default()), Err(RewardError::Config(_))));
    }
}
