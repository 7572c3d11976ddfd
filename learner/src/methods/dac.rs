//! DAC (Kostrikov et al. 2019, google-research `dac/`), on our TD3:
//!
//! - **Absorbing states.** Every observation the networks see has one more dimension, an indicator
//!   (0 for a real state). A true termination (never a time limit) leads to the absorbing state
//!   `s_abs = (0, .., 0, 1)`, which loops on itself with action 0. DAC stores that loop as one extra
//!   transition per termination; we keep replay as it is and draw the same distribution from it:
//!   a uniform slot is accepted always when it is a termination and with probability 1/2 otherwise,
//!   and an accepted termination is either itself or its absorbing transition, with equal chance.
//!   Every row is then equally likely, as in a replay that holds both.
//! - **Target.** `y = r + gamma min Q'(s', clip(pi'(s') + noise) * max(0, mask))` with mask 1 (not
//!   done), 0 (done: `s'` is `s_abs`) or -1 (absorbing): no `(1 - done)` factor, so the absorbing
//!   state's value is learned, and the next action is 0 wherever `s'` is absorbing. The actor loss
//!   skips absorbing rows.
//! - **Reward.** `r = D(s, a)`, the logit of the [`Discriminator`] (DAC's "airl" form), recomputed
//!   with the current discriminator for every minibatch; the critics train on agent replay only.
//! - **Discriminator.** 256-256 tanh, Adam 1e-3, sigmoid cross-entropy of expert rows (label 1)
//!   against policy rows (label 0), 100 of each, plus 10 times the gradient penalty on random
//!   interpolates of the two.
//! - **Schedule.** DAC makes T discriminator updates and then T TD3 updates after each episode of
//!   T steps; our learner runs beside its actors, so each of its updates is one discriminator update
//!   followed by one TD3 update: the same counts, interleaved. The actor's learning rate halves every
//!   `actor_lr_halving_every` updates and its gradient is clipped to norm 40. DAC's 1e3 (1e4 for
//!   HalfCheetah, Ant) uniform-random start steps are the run's `rate.min_inserts`.
//!
//! DAC's TD3 networks are 400-300; ours stay the learner's 256-256 (RESULTS.md says so).

use candle_core::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::discriminator::{DiscAdam, DiscTerms, Discriminator};
use super::expert::ExpertTransitions;
use crate::kernels::AdamHyper;
use crate::replay::{Batch, ReplayBuffer};
use crate::LearnerError;

/// DAC's settings (its authors' values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DacConfig {
    /// Hidden widths of the discriminator (tanh).
    pub hidden: [usize; 2],
    /// Adam learning rate of the discriminator.
    pub lr: f32,
    /// Weight of the gradient penalty.
    pub gradient_penalty: f32,
    /// Policy rows, and as many expert rows, per discriminator update.
    pub disc_batch: usize,
    /// The actor's learning rate halves every this many updates (0: never).
    pub actor_lr_halving_every: u64,
    /// The actor's gradient is scaled down to at most this global norm.
    pub actor_grad_clip: f32,
}

impl Default for DacConfig {
    fn default() -> Self {
        DacConfig {
            hidden: [256, 256],
            lr: 1e-3,
            gradient_penalty: 10.0,
            disc_batch: 100,
            actor_lr_halving_every: 100_000,
            actor_grad_clip: 40.0,
        }
    }
}

impl DacConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.hidden.contains(&0) || self.disc_batch == 0 {
            return Err("dac.hidden and dac.disc_batch must be positive".into());
        }
        for (name, v) in [("dac.lr", self.lr), ("dac.actor_grad_clip", self.actor_grad_clip)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be positive and finite, got {v}"));
            }
        }
        if !(self.gradient_penalty.is_finite() && self.gradient_penalty >= 0.0) {
            return Err(format!("dac.gradient_penalty must be >= 0, got {}", self.gradient_penalty));
        }
        Ok(())
    }
}

/// What a drawn row stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Row {
    /// A transition that did not terminate (mask 1).
    Plain,
    /// A termination: its next state is absorbing (mask 0).
    Terminal,
    /// The absorbing state's own loop `(s_abs, 0, s_abs)` (mask -1).
    Absorbing,
}

impl Row {
    /// DAC's mask.
    pub fn mask(self) -> f32 {
        match self {
            Row::Plain => 1.0,
            Row::Terminal => 0.0,
            Row::Absorbing => -1.0,
        }
    }
}

/// Draws one row of a pool of `n` transitions in which each termination also stands for its
/// absorbing transition (see the module doc): the index and what the row is.
pub fn draw(n: usize, terminal: impl Fn(usize) -> bool, rng: &mut ChaCha8Rng) -> (usize, Row) {
    loop {
        let i = rng.random_range(0..n);
        if terminal(i) {
            return (i, if rng.random_bool(0.5) { Row::Absorbing } else { Row::Terminal });
        }
        if rng.random_bool(0.5) {
            return (i, Row::Plain);
        }
    }
}

/// Appends `obs ⊕ flag` (the flag 1 only for the absorbing state, whose `obs` part is zeros).
fn push_state(out: &mut Vec<f32>, obs: &[f32], absorbing: bool) {
    if absorbing {
        out.extend(std::iter::repeat_n(0.0, obs.len()));
        out.push(1.0);
    } else {
        out.extend_from_slice(obs);
        out.push(0.0);
    }
}

/// Appends the discriminator's / critic's input `[s ⊕ flag, a]` of a row.
fn push_input(out: &mut Vec<f32>, obs: &[f32], action: &[f32], row: Row) {
    let absorbing = row == Row::Absorbing;
    push_state(out, obs, absorbing);
    if absorbing {
        out.extend(std::iter::repeat_n(0.0, action.len()));
    } else {
        out.extend_from_slice(action);
    }
}

/// Fills `batch` with `size` agent rows in the absorbing-state layout (observations of
/// `obs_dim + 1`), rewards 0 until [`Dac::relabel`] sets them. `not_done` is 1 for every row (DAC
/// bootstraps everywhere); `next_absorbing` marks the rows whose next state is absorbing (mask <= 0:
/// their next action is 0) and `absorbing` those that are the absorbing loop (no actor loss).
pub fn sample(
    replay: &ReplayBuffer,
    rng: &mut ChaCha8Rng,
    size: usize,
    batch: &mut Batch,
) -> Result<(), LearnerError> {
    if replay.is_empty() {
        return Err(crate::ReplayError::Empty.into());
    }
    batch.clear();
    for _ in 0..size {
        let (slot, row) = draw(replay.len(), |i| replay.is_terminal(i), rng);
        let (obs, action, next) = replay.row(slot);
        push_input(&mut batch.obs_action, obs, action, row);
        push_state(&mut batch.obs, obs, row == Row::Absorbing);
        push_state(&mut batch.next_obs, next, row != Row::Plain);
        batch.reward.push(0.0);
        batch.r_ub.push(0.0);
        batch.not_done.push(1.0);
        batch.next_absorbing.push(row != Row::Plain);
        batch.absorbing.push(row == Row::Absorbing);
        batch.size += 1;
    }
    Ok(())
}

/// DAC's state beside the TD3 networks: the discriminator and its optimiser.
#[derive(Debug, Clone)]
pub struct Dac {
    pub config: DacConfig,
    pub disc: Discriminator,
    pub adam: DiscAdam,
    expert_rows: Vec<f32>,
    policy_rows: Vec<f32>,
}

impl Dac {
    /// A fresh discriminator on rows of `obs_dim + 1 + act_dim`.
    pub fn new(
        config: &DacConfig,
        obs_dim: usize,
        act_dim: usize,
        adam: (f32, f32, f32),
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, LearnerError> {
        let disc = Discriminator::new(rng, obs_dim + 1 + act_dim, config.hidden)?;
        let hyper = AdamHyper { lr: config.lr, beta1: adam.0, beta2: adam.1, eps: adam.2 };
        Ok(Dac {
            adam: DiscAdam::new(&disc, hyper),
            disc,
            config: config.clone(),
            expert_rows: Vec::new(),
            policy_rows: Vec::new(),
        })
    }

    /// One discriminator update: `disc_batch` policy rows from replay and as many expert rows
    /// (absorbing transitions drawn as in [`sample`]), cross-entropy plus the gradient penalty on
    /// interpolates `u x_expert + (1 - u) x_policy`, `u ~ U(0, 1)` per row.
    pub fn update_discriminator(
        &mut self,
        replay: &ReplayBuffer,
        expert: &ExpertTransitions,
        rng: &mut ChaCha8Rng,
    ) -> Result<DiscTerms, LearnerError> {
        if replay.is_empty() || expert.num_transitions() == 0 {
            return Err(LearnerError::Method("DAC needs agent replay and expert transitions".into()));
        }
        let n = self.config.disc_batch;
        let width = self.disc.input_dim();
        self.policy_rows.clear();
        self.expert_rows.clear();
        for _ in 0..n {
            let (slot, row) = draw(replay.len(), |i| replay.is_terminal(i), rng);
            let (obs, action, _) = replay.row(slot);
            push_input(&mut self.policy_rows, obs, action, row);
            let (i, row) = draw(expert.num_transitions(), |i| expert.transition(i).2 == 0.0, rng);
            let (obs, action, _) = expert.transition(i);
            push_input(&mut self.expert_rows, obs, action, row);
        }
        let mut mixed = Vec::with_capacity(n * width);
        for (e, p) in self.expert_rows.chunks_exact(width).zip(self.policy_rows.chunks_exact(width)) {
            let u: f32 = rng.random_range(0.0..1.0);
            mixed.extend(e.iter().zip(p).map(|(e, p)| u * e + (1.0 - u) * p));
        }
        let tensor = |v: &[f32]| Tensor::from_slice(v, (n, width), &Device::Cpu);
        let (expert_t, policy_t, mixed_t) =
            (tensor(&self.expert_rows)?, tensor(&self.policy_rows)?, tensor(&mixed)?);
        let (mut terms, class) = self.disc.classification(&expert_t, &policy_t)?;
        let (penalty, gp) = self.disc.gradient_penalty(&mixed_t, self.config.gradient_penalty)?;
        terms.penalty = penalty;
        self.adam.apply(&self.disc, &[&class, &gp])?;
        Ok(terms)
    }

    /// Sets every row's reward to the discriminator's logit of its `[s ⊕ flag, a]`.
    pub fn relabel(&self, batch: &mut Batch) -> Result<(), LearnerError> {
        let width = self.disc.input_dim();
        let x = Tensor::from_slice(&batch.obs_action, (batch.size, width), &Device::Cpu)?;
        batch.reward = self.disc.logits(&x)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;
    use crate::replay::Transition;

    #[test]
    fn every_row_of_replay_with_absorbing_transitions_is_equally_likely() {
        // 4 transitions, slot 1 a termination: the pool DAC stores is 5 rows (slot 1 twice, once
        // as its absorbing loop), each with probability 1/5.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut counts = std::collections::HashMap::new();
        let n = 200_000;
        for _ in 0..n {
            *counts.entry(draw(4, |i| i == 1, &mut rng)).or_insert(0usize) += 1;
        }
        let expected =
            [(0, Row::Plain), (1, Row::Terminal), (1, Row::Absorbing), (2, Row::Plain), (3, Row::Plain)];
        assert_eq!(counts.len(), 5, "{counts:?}");
        for key in expected {
            let p = counts[&key] as f64 / n as f64;
            assert!((p - 0.2).abs() < 0.005, "{key:?}: {p}");
        }
    }

    #[test]
    fn terminations_lead_to_the_absorbing_state_which_loops_with_action_zero() {
        let mut replay = ReplayBuffer::new(8, 2, 1);
        for step in 0..2u32 {
            let obs = [step as f32 + 1.0, 5.0];
            replay
                .push(Transition {
                    actor: 0,
                    episode: 0,
                    step,
                    obs: &obs,
                    action: &[0.5],
                    next_obs: &[obs[0] + 1.0, 5.0],
                    r_g: 0.0,
                    r_ub: 0.0,
                    env_reward: 1.0,
                    terminal: step == 1,
                })
                .unwrap();
        }
        let mut batch = Batch::default();
        sample(&replay, &mut ChaCha8Rng::seed_from_u64(2), 400, &mut batch).unwrap();
        let mut seen = [false; 3];
        for j in 0..batch.size {
            let (obs, next, sa) = (
                &batch.obs[j * 3..j * 3 + 3],
                &batch.next_obs[j * 3..j * 3 + 3],
                &batch.obs_action[j * 4..j * 4 + 4],
            );
            assert_eq!(batch.not_done[j], 1.0, "DAC bootstraps every row");
            match (obs, batch.absorbing[j], batch.next_absorbing[j]) {
                ([1.0, 5.0, 0.0], false, false) => {
                    seen[0] = true;
                    assert_eq!(next, [2.0, 5.0, 0.0]);
                    assert_eq!(sa, [1.0, 5.0, 0.0, 0.5]);
                }
                ([2.0, 5.0, 0.0], false, true) => {
                    seen[1] = true;
                    assert_eq!(next, [0.0, 0.0, 1.0], "the termination's next state is absorbing");
                }
                ([0.0, 0.0, 1.0], true, true) => {
                    seen[2] = true;
                    assert_eq!(next, [0.0, 0.0, 1.0]);
                    assert_eq!(sa, [0.0, 0.0, 1.0, 0.0], "the absorbing loop's action is 0");
                }
                other => panic!("row {j}: {other:?}"),
            }
        }
        assert_eq!(seen, [true; 3]);
    }
}
