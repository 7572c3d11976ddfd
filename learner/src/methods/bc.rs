//! Behavioural cloning: supervised regression of the actor on the expert's (s, a) pairs, with no
//! environment interaction.
//!
//! pillbox trains a Gaussian policy by negative log-likelihood and acts with its mean; on our
//! deterministic TD3 actor the same regression of the mean is the mean squared error
//! `L = 1/(B A) sum_{j,k} (pi(s_j)_k - a_jk)^2` (the paper's BC error is this on all pairs). Its
//! settings are pillbox's: minibatches of 32, Adam at 1e-3, 5e5 of them.
//!
//! The pairs are the expert set's (variant `bc`: 5 x 50 subsampled steps, which a 256-256 network
//! overfits heavily) or every step of the demonstrations (`bc-full`, pillbox's protocol).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::expert::ExpertTransitions;

/// BC's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcConfig {
    /// Pairs per minibatch (pillbox: 32).
    pub batch_size: usize,
    /// Adam learning rate of the actor (pillbox: 1e-3); replaces `actor_lr`.
    pub lr: f32,
    /// Minibatches in all (pillbox: 5e5). The run evaluates every `eval_every` of them: with no
    /// environment steps, the service's schedule counts updates.
    pub updates: u64,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig { batch_size: 32, lr: 1e-3, updates: 500_000 }
    }
}

impl BcConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.batch_size == 0 || self.updates == 0 {
            return Err("bc.batch_size and bc.updates must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(format!("bc.lr must be positive and finite, got {}", self.lr));
        }
        Ok(())
    }
}

/// Draws `size` pairs uniformly (with replacement) into `obs` (`[size, obs_dim]`) and `actions`.
pub fn sample(
    expert: &ExpertTransitions,
    rng: &mut ChaCha8Rng,
    size: usize,
    obs: &mut Vec<f32>,
    actions: &mut Vec<f32>,
) {
    let (o, a) = (expert.obs_dim(), expert.act_dim());
    obs.clear();
    actions.clear();
    for _ in 0..size {
        let i = rng.random_range(0..expert.num_pairs());
        obs.extend_from_slice(&expert.pair_observations()[i * o..(i + 1) * o]);
        actions.extend_from_slice(&expert.pair_actions()[i * a..(i + 1) * a]);
    }
}

/// The regression loss of the actor's outputs `pi` against the expert's `actions` (same layout),
/// and its gradient with respect to `pi`, written into `grad`.
pub fn loss(pi: &[f32], actions: &[f32], grad: &mut Vec<f32>) -> f32 {
    let scale = 1.0 / pi.len().max(1) as f32;
    grad.clear();
    let mut sum = 0.0;
    for (&p, &a) in pi.iter().zip(actions) {
        let e = p - a;
        sum += e * e;
        grad.push(2.0 * scale * e);
    }
    sum * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loss_is_the_mean_squared_error_and_its_gradient_matches_finite_differences() {
        let pi = [0.5, -0.25, 1.0, 0.0];
        let a = [0.0, 0.25, 1.0, -1.0];
        let mut g = Vec::new();
        // (0.25 + 0.25 + 0 + 1) / 4.
        assert_eq!(loss(&pi, &a, &mut g), 0.375);
        for i in 0..pi.len() {
            let (mut up, mut down) = (pi, pi);
            up[i] += 1e-3;
            down[i] -= 1e-3;
            let fd = (loss(&up, &a, &mut Vec::new()) - loss(&down, &a, &mut Vec::new())) / 2e-3;
            assert!((fd - g[i]).abs() < 1e-3, "{i}: {fd} vs {}", g[i]);
        }
    }
}
