//! Reward configuration and the mapping from a transport cost to a reward (paper eq. 5, PWIL).

use serde::{Deserialize, Serialize};

use crate::RewardError;

/// Constants of the greedy coupling and of the reward mapping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Reward scale: `r = alpha * exp(-sigma * e)` (PWIL: 5).
    pub alpha: f64,
    /// Reward sharpness: `sigma = beta * T / sqrt(D)` (PWIL: 5).
    pub beta: f64,
    /// Fixed episode horizon T; each agent atom carries mass `1/T - mass_epsilon`. Unset (the
    /// default): the task's horizon, filled in by whoever knows the task ([`Self::with_task_horizon`]:
    /// `cemd up`, `cemd-reward-server run --env`, the learner), so that a 250-step task's episode
    /// uses all of the expert's mass rather than a quarter of it; an explicit T wins.
    pub horizon: Option<usize>,
    /// Subtracted from each agent atom's mass `1/T`. PWIL uses 1e-6 "for float safety", so that T
    /// atoms never quite exhaust the expert capacity; the default follows PWIL so that costs match
    /// its rewarder. Set 0 for the paper's exact `1/T`. Both the greedy cost and the lower bound use
    /// the same mass, so `e_LB <= e_g` holds exactly.
    pub mass_epsilon: f64,
    /// Which atom the upper-bound reward `r_UB` measures a step against (`nearest`, the paper's:
    /// the nearest atom, capacity ignored; or `nearest-open`, which cannot be farmed).
    pub upper_bound: UpperBound,
}

/// The atom of the upper-bound cost `e_LB = w * d(x, y)`. Both satisfy the paper's eq. 7
/// (`e_LB <= e_g`, so `r_UB >= r_g`) at every step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum UpperBound {
    /// The paper's eq. 6: the nearest expert atom, whether or not its capacity is used up. A pose
    /// held near one atom keeps earning it for ever while `r_g` moves on to farther atoms, so a
    /// policy can farm `L_gUB` by standing still (RESULTS.md, "Why CEMD lost").
    #[default]
    Nearest,
    /// The nearest atom that still has capacity at this step (the nearest one when all are
    /// used up). The greedy coupling visits open atoms nearest first, so its first atom is this
    /// one and every later atom is farther: the bound still holds, and an atom, once used up,
    /// stops paying. It is tighter than `nearest` (closer to `r_g`), so it lifts `r_g` less.
    NearestOpen,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self { alpha: 5.0, beta: 5.0, horizon: None, mass_epsilon: 1e-6, upper_bound: UpperBound::Nearest }
    }
}

impl RewardConfig {
    /// This config with T = `task_horizon` where it does not set T itself.
    pub fn with_task_horizon(&self, task_horizon: usize) -> Self {
        Self { horizon: Some(self.horizon.unwrap_or(task_horizon)), ..self.clone() }
    }

    /// The horizon T, refused when unset or 0.
    pub fn horizon(&self) -> Result<usize, RewardError> {
        match self.horizon {
            None => Err(RewardError::Config(
                "the horizon T is unset: name the task (its horizon is T) or set reward.horizon".into(),
            )),
            Some(0) => Err(RewardError::Config("horizon must be at least 1".into())),
            Some(t) => Ok(t),
        }
    }

    /// Checks the constants and returns the agent atom mass `1/T - mass_epsilon`.
    pub fn agent_mass(&self) -> Result<f64, RewardError> {
        let horizon = self.horizon()?;
        if !self.alpha.is_finite() || !self.beta.is_finite() || self.beta < 0.0 {
            return Err(RewardError::Config(format!(
                "alpha ({}) must be finite and beta ({}) finite and >= 0",
                self.alpha, self.beta
            )));
        }
        let mass = 1.0 / horizon as f64 - self.mass_epsilon;
        if !(self.mass_epsilon >= 0.0 && mass > 0.0) {
            return Err(RewardError::Config(format!(
                "mass_epsilon {} must be >= 0 and below 1/horizon = {}",
                self.mass_epsilon,
                1.0 / horizon as f64
            )));
        }
        Ok(mass)
    }

    /// `sigma = beta * T / sqrt(D)`, D = obs_dim + act_dim (also in state-only mode, as PWIL).
    pub fn sigma(&self, reward_dim: usize) -> Result<f64, RewardError> {
        Ok(self.beta * self.horizon()? as f64 / (reward_dim as f64).sqrt())
    }
}

/// `r = alpha * exp(-sigma * cost)`.
pub fn reward_of_cost(alpha: f64, sigma: f64, cost: f64) -> f64 {
    alpha * (-sigma * cost).exp()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_pwil_and_sigma_is_hand_computed() {
        let c = RewardConfig::default().with_task_horizon(1000);
        assert_eq!((c.alpha, c.beta, c.horizon), (5.0, 5.0, Some(1000)));
        assert!((c.agent_mass().unwrap() - 0.000999).abs() < 1e-15);
        // D = 16: sigma = 5 * 1000 / 4.
        assert_eq!(c.sigma(16).unwrap(), 1250.0);
        assert!((reward_of_cost(5.0, 1250.0, 0.001) - 5.0 * (-1.25f64).exp()).abs() < 1e-15);
        assert_eq!(reward_of_cost(5.0, 1.0, 0.0), 5.0);
    }

    #[test]
    fn bad_constants_are_refused() {
        let t = Some(1000);
        for c in [
            RewardConfig { horizon: Some(0), ..Default::default() },
            RewardConfig { mass_epsilon: -1.0, horizon: t, ..Default::default() },
            RewardConfig { mass_epsilon: 0.001, horizon: t, ..Default::default() },
            RewardConfig { beta: f64::NAN, horizon: t, ..Default::default() },
        ] {
            assert!(matches!(c.agent_mass(), Err(RewardError::Config(_))), "{c:?}");
        }
    }

    #[test]
    fn toml_round_trip() {
        let c = RewardConfig { alpha: 2.0, ..Default::default() };
        let text = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<RewardConfig>(&text).unwrap(), c);
        let partial: RewardConfig = serde_json::from_str(r#"{"beta": 1.0}"#).unwrap();
        assert_eq!(partial.horizon, None);
        let set: RewardConfig = serde_json::from_str(r#"{"horizon": 500}"#).unwrap();
        assert_eq!(set.horizon, Some(500), "configs written before T was optional read as they did");
    }

    #[test]
    fn the_task_sets_t_unless_the_config_does() {
        let unset = RewardConfig::default();
        let err = unset.agent_mass().unwrap_err().to_string();
        assert!(err.contains("horizon T is unset"), "{err}");
        assert_eq!(unset.with_task_horizon(250).horizon().unwrap(), 250);
        let explicit = RewardConfig { horizon: Some(400), ..Default::default() };
        assert_eq!(explicit.with_task_horizon(250).horizon().unwrap(), 400, "an explicit T wins");
    }
}
