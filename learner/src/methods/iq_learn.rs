//! IQ-Learn (Garg et al. 2021, "IQ-Learn: Inverse soft-Q Learning for Imitation"), online, on the
//! learner's SAC, as the authors' code runs it on MuJoCo (Div99/IQ-Learn: `iq.py`'s `iq_loss`,
//! `train_iq.py`'s `iq_update`, `conf/method/iq.yaml`, `conf/agent/sac.yaml`, `scripts/run_mujoco.sh`).
//!
//! There is no reward: the critic *is* the imitation. With `y = gamma (1 - d) V'(s')`, the soft value
//! of the successor under the target critics (`V'(s) = min Q'(s, a) - alpha log pi(a|s)`, `a ~ pi`),
//! and `V(s) = min Q(s, a~) - alpha log pi(a~|s)` under the online critics, each update minimises
//!
//! ```text
//! L = -E_expert[Q(s, a) - y]                                    the inverse soft-Q term
//!     + (1 - gamma) E_expert[V(s)]          (value_loss = "v0")   the initial-state value,
//!       or E_all[V(s) - y]                  (value_loss = "value") its online form
//!       or E_expert[V(s) - y]               (value_loss = "value-expert") on the expert's states
//!     + 1/(4 div_alpha) E_all[r^2],  r = Q(s, a) - y on expert rows, Q(s, a~) - y on agent rows
//! ```
//!
//! (the chi-squared regulariser on both kinds of rows, the authors' `method.regularize = True`).
//! A minibatch is `batch_size` agent rows and `batch_size` expert rows, in that order; the expert's
//! are every step of the expert set's demonstration episodes (the authors: `subsample_freq` 1).
//! The actor makes SAC's step on both kinds of observations at a fixed temperature
//! (`learn_temp = false`), the target critics follow by Polyak averaging every update.
//!
//! Where ours differs from the authors' code (each deliberate):
//! - Twin critics with the authors' `DoubleQCritic` formula (`V` and `Q(s, a~)` through the
//!   smaller critic, the loss averaged over both); their MuJoCo configs pick a single critic.
//! - One action sample `a~ ~ pi(s)` per row serves `V(s)` and `Q(s, a~)` (theirs draws one for
//!   each of `getV`, `sampleQ` and the `v0` term: the same expectation, less noise).
//! - The run starts with the task's uniform-random steps (`rate.min_inserts`) where theirs samples
//!   the fresh policy for its first 1280 steps; plans set `min_inserts = 1280`.
//! - The metrics' `loss_g` column holds the critic's whole IQ objective (it has no TD loss).
//!
//! The authors' per-robot choices (`scripts/run_mujoco.sh`), which a plan sets per task
//! (`plans/iq-learn.toml`): `value_loss` `v0` and temperature 1e-2 on hopper and walker2d (the
//! defaults), `value` and 1e-2 on halfcheetah, `value` and 1e-3 on ant, `v0` and 1 on humanoid.

use candle_core::{Device, Tensor};
use cemd_proto::action_bounds::ActionBox;
use cemd_proto::policy::TanhGaussian;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::expert::ExpertTransitions;
use crate::kernels::to_host;
use crate::mlp::{Grads, MlpGroup};
use crate::replay::{Batch, ReplayBuffer};
use crate::sac;
use crate::LearnerError;

/// What the critic's second term takes the value of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ValueLoss {
    /// `(1 - gamma) E_expert[V(s)]`: the expert's states stand for the initial ones (the authors'
    /// choice on hopper, walker2d and humanoid).
    V0,
    /// `E_all[V(s) - y]` over agent and expert rows (theirs on halfcheetah and ant).
    Value,
    /// `E_expert[V(s) - y]`, the expert's rows alone (the authors' `value_expert`, "works offline").
    ValueExpert,
}

/// IQ-Learn's settings (variant `iq-learn`, `[learner.iq_learn]`); the rest is SAC's and the
/// learner's (critic lr 3e-4, gamma 0.99, tau 0.005, batch 256 of each kind, 256-256 networks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IqLearnConfig {
    /// The chi-squared divergence's `alpha`: the regulariser is `1 / (4 alpha) E[r^2]` (theirs: 0.5).
    pub divergence_alpha: f32,
    /// The value term (theirs: `v0` on hopper, walker2d, humanoid; `value` on halfcheetah, ant).
    pub value_loss: ValueLoss,
    /// The actor's Adam learning rate (theirs: 3e-5 on every MuJoCo task, a tenth of the critic's).
    pub actor_lr: f32,
    /// SAC's temperature, fixed (theirs: 1e-2; 1e-3 on ant, 1 on humanoid).
    pub temperature: f32,
}

impl Default for IqLearnConfig {
    fn default() -> Self {
        Self { divergence_alpha: 0.5, value_loss: ValueLoss::V0, actor_lr: 3e-5, temperature: 1e-2 }
    }
}

impl IqLearnConfig {
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("divergence_alpha", self.divergence_alpha),
            ("actor_lr", self.actor_lr),
            ("temperature", self.temperature),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("iq_learn.{name} must be positive and finite, got {v}"));
            }
        }
        Ok(())
    }
}

/// Fills `batch` with `size` uniform agent rows, then `size` uniform expert transitions (`2 size`
/// rows in all; rewards 0: IQ-Learn reads none).
pub fn sample(
    replay: &ReplayBuffer,
    expert: &ExpertTransitions,
    rng: &mut ChaCha8Rng,
    size: usize,
    batch: &mut Batch,
) -> Result<(), LearnerError> {
    super::expert::agent_then_expert(replay, expert, rng, (size, 0.0), (size, 0.0), batch)
}

/// The critic objective's terms on one minibatch, each as minimised (averaged over both critics).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct IqTerms {
    /// `-E_expert[Q(s, a) - y]`.
    pub soft_q: f32,
    /// The value term (`v0` or `value`).
    pub value: f32,
    /// `1 / (4 div_alpha) E_all[r^2]`.
    pub chi2: f32,
    pub total: f32,
    /// Mean of both critics' `Q(s, a)` over the minibatch's rows.
    pub mean_q: f32,
}

/// The minibatch as the loss sees it: `n` rows, the last `expert` of them the expert's.
pub struct Rows<'a> {
    /// `[2, 2n]` critic-major: critic `c` at `(s_j, a_j)` in `[c][j]`, at `(s_j, a~_j)` in `[c][n + j]`.
    pub q: &'a [f32],
    /// `[n]`: `log pi(a~_j | s_j)`.
    pub log_pi: &'a [f32],
    /// `[n]`: `gamma (1 - d_j) V'(s'_j)`.
    pub y: &'a [f32],
    pub expert: usize,
}

/// IQ-Learn's critic loss and its gradient w.r.t. `rows.q` (written to `grad`, the same layout).
/// `temperature` is SAC's alpha (in `V`), `gamma` the discount (in the `v0` term).
pub fn critic_loss(
    rows: &Rows<'_>,
    cfg: &IqLearnConfig,
    temperature: f32,
    gamma: f32,
    grad: &mut Vec<f32>,
) -> IqTerms {
    let n = rows.y.len();
    let (e, first_expert) = (rows.expert as f32, n - rows.expert);
    let chi_weight = 1.0 / (4.0 * cfg.divergence_alpha * n as f32);
    grad.clear();
    grad.resize(rows.q.len(), 0.0);
    let mut t = IqTerms::default();
    for j in 0..n {
        let expert = j >= first_expert;
        let y = rows.y[j];
        // Q(s, a~) through the smaller critic (the first on a tie), and the soft value.
        let (q0, q1) = (rows.q[n + j], rows.q[3 * n + j]);
        let c = if q0 <= q1 { 0 } else { 1 };
        let p = q0.min(q1);
        let v = p - temperature * rows.log_pi[j];
        let mut d_p = 0.0;
        match cfg.value_loss {
            ValueLoss::Value => {
                t.value += (v - y) / n as f32;
                d_p += 1.0 / n as f32;
            }
            ValueLoss::V0 if expert => {
                t.value += (1.0 - gamma) * v / e;
                d_p += (1.0 - gamma) / e;
            }
            ValueLoss::V0 => {}
            ValueLoss::ValueExpert if expert => {
                t.value += (v - y) / e;
                d_p += 1.0 / e;
            }
            ValueLoss::ValueExpert => {}
        }
        if expert {
            for critic in 0..2 {
                let i = critic * 2 * n + j;
                let r = rows.q[i] - y;
                t.soft_q -= 0.5 * r / e;
                t.chi2 += 0.5 * chi_weight * r * r;
                grad[i] = -0.5 / e + chi_weight * r;
            }
        } else {
            let r = p - y;
            t.chi2 += chi_weight * r * r;
            d_p += 2.0 * chi_weight * r;
        }
        grad[c * 2 * n + n + j] += d_p;
        t.mean_q += 0.5 * (rows.q[j] + rows.q[2 * n + j]) / n as f32;
    }
    t.total = t.soft_q + t.value + t.chi2;
    t
}

/// The critic step's loss and gradient w.r.t. every critic parameter, on a minibatch of
/// [`sample`]'s layout with its soft targets `y` (`crate::Learner`'s SAC targets at reward 0): draws
/// `a~ ~ pi(s)` for every row, then runs the critics once over the stacked `(s, a)` and `(s, a~)` rows.
#[allow(clippy::too_many_arguments)]
pub(crate) fn critic_gradients(
    critic: &MlpGroup,
    actor: &MlpGroup,
    head: &TanhGaussian,
    bounds: &ActionBox,
    batch: &Batch,
    y: &[f32],
    (cfg, temperature, gamma): (&IqLearnConfig, f32, f32),
    ones: &Tensor,
    rng: &mut ChaCha8Rng,
    grad: &mut Vec<f32>,
) -> Result<(IqTerms, Grads), LearnerError> {
    let n = batch.size;
    let (o, a) = (batch.obs.len() / n.max(1), bounds.dim());
    let obs = Tensor::from_slice(&batch.obs, (n, o), &Device::Cpu)?;
    let policy = sac::sample(head, bounds, &to_host(actor.forward(&obs)?.output())?, rng);
    let mut sa = Vec::with_capacity(2 * n * (o + a));
    sa.extend_from_slice(&batch.obs_action);
    for (row, action) in batch.obs.chunks_exact(o).zip(policy.actions.chunks_exact(a)) {
        sa.extend_from_slice(row);
        sa.extend_from_slice(action);
    }
    let cache = critic.forward(&Tensor::from_vec(sa, (2 * n, o + a), &Device::Cpu)?)?;
    let q = to_host(cache.output())?;
    let rows = Rows { q: &q, log_pi: &policy.log_prob, y, expert: n / 2 };
    let terms = critic_loss(&rows, cfg, temperature, gamma, grad);
    let d_q = Tensor::from_slice(grad, (critic.groups, 2 * n, 1), &Device::Cpu)?;
    let (grads, _) = critic.backward(&cache, &d_q, ones, true, false)?;
    let grads = grads.ok_or_else(|| LearnerError::Shape("critic backward returned no gradients".into()))?;
    Ok((terms, grads))
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    use super::*;
    use crate::methods::expert::tests::demos;
    use crate::methods::expert::Selection;
    use crate::replay::Transition;

    /// The loss by hand in f64, straight from the authors' expressions: each critic's `iq_loss`
    /// (first term, value term, regulariser), averaged over the two. `q` as [`Rows::q`].
    fn loss64(
        q: &[f64],
        log_pi: &[f64],
        y: &[f64],
        expert: usize,
        cfg: &IqLearnConfig,
        temperature: f64,
        gamma: f64,
    ) -> f64 {
        let n = y.len();
        let is_expert = |j: usize| j >= n - expert;
        let mean = |xs: Vec<f64>| xs.iter().sum::<f64>() / xs.len() as f64;
        let q = |c: usize, j: usize| q[c * 2 * n + j];
        let policy_q: Vec<f64> = (0..n).map(|j| q(0, n + j).min(q(1, n + j))).collect();
        let v: Vec<f64> = (0..n).map(|j| policy_q[j] - temperature * log_pi[j]).collect();
        let per_critic = |c: usize| {
            let reward: Vec<f64> = (0..n).filter(|&j| is_expert(j)).map(|j| q(c, j) - y[j]).collect();
            let mut loss = -mean(reward.clone());
            loss += match cfg.value_loss {
                ValueLoss::Value => mean((0..n).map(|j| v[j] - y[j]).collect()),
                ValueLoss::V0 => {
                    (1.0 - gamma) * mean((0..n).filter(|&j| is_expert(j)).map(|j| v[j]).collect())
                }
                ValueLoss::ValueExpert => {
                    mean((0..n).filter(|&j| is_expert(j)).map(|j| v[j] - y[j]).collect())
                }
            };
            // torch.cat([(current_Q - y)[is_expert], (policy_Q - y)[~is_expert]]).
            let mut regularised = reward;
            regularised.extend((0..n).filter(|&j| !is_expert(j)).map(|j| policy_q[j] - y[j]));
            loss + mean(regularised.iter().map(|r| r * r).collect()) / (4.0 * cfg.divergence_alpha as f64)
        };
        0.5 * (per_critic(0) + per_critic(1))
    }

    fn wide(xs: &[f32]) -> Vec<f64> {
        xs.iter().map(|&x| x as f64).collect()
    }

    fn random_rows(rng: &mut ChaCha8Rng, n: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let q = (0..4 * n).map(|_| rng.random_range(-3.0..3.0)).collect();
        let log_pi = (0..n).map(|_| rng.random_range(-4.0..1.0)).collect();
        let y = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
        (q, log_pi, y)
    }

    #[test]
    fn the_loss_matches_the_authors_expressions_and_its_gradient_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for value_loss in [ValueLoss::V0, ValueLoss::Value, ValueLoss::ValueExpert] {
            let cfg = IqLearnConfig { value_loss, divergence_alpha: 0.7, ..Default::default() };
            let (n, expert) = (7, 3);
            let (q, log_pi, y) = random_rows(&mut rng, n);
            let rows = Rows { q: &q, log_pi: &log_pi, y: &y, expert };
            let mut grad = Vec::new();
            let terms = critic_loss(&rows, &cfg, 0.2, 0.9, &mut grad);
            let want = loss64(&wide(&q), &wide(&log_pi), &wide(&y), expert, &cfg, 0.2, 0.9);
            assert!(
                (terms.total as f64 - want).abs() < 1e-5 * (1.0 + want.abs()),
                "{value_loss:?}: {terms:?} vs {want}"
            );
            assert!((terms.total - (terms.soft_q + terms.value + terms.chi2)).abs() < 1e-6);
            for i in 0..q.len() {
                let h = 1e-3f32;
                let at = |delta: f32| {
                    let mut moved = wide(&q);
                    moved[i] += delta as f64;
                    loss64(&moved, &wide(&log_pi), &wide(&y), expert, &cfg, 0.2, 0.9)
                };
                let fd = (at(h) - at(-h)) / (2.0 * h as f64);
                assert!((fd - grad[i] as f64).abs() < 1e-3, "{value_loss:?} q[{i}]: fd {fd} vs {}", grad[i]);
            }
            // The agent rows' own actions enter nothing: only their states and successors do.
            assert!((0..n - expert).all(|j| grad[j] == 0.0 && grad[2 * n + j] == 0.0), "{grad:?}");
        }
    }

    #[test]
    fn the_regulariser_and_the_value_term_are_the_only_terms_on_agent_rows() {
        // Every row the agent's: the inverse soft-Q term is empty; raising Q(s, a~) above y costs
        // through the regulariser and the value term alone.
        let cfg = IqLearnConfig { value_loss: ValueLoss::Value, ..Default::default() };
        let (q, log_pi, y) = (vec![0.0, 0.0, 2.0, 1.0, 0.0, 0.0, 3.0, 4.0], vec![0.0, 0.0], vec![1.0, 1.0]);
        let mut grad = Vec::new();
        let t = critic_loss(&Rows { q: &q, log_pi: &log_pi, y: &y, expert: 0 }, &cfg, 0.0, 0.99, &mut grad);
        assert_eq!(t.soft_q, 0.0);
        // Q(s, a~) = min(2, 3) = 2 and min(1, 4) = 1: value mean(2 - 1, 1 - 1) = 0.5, chi2 (1 + 0) / (2 * 2).
        assert!((t.value - 0.5).abs() < 1e-6 && (t.chi2 - 0.25).abs() < 1e-6, "{t:?}");
    }

    #[test]
    fn a_minibatch_is_agent_rows_then_expert_rows_at_reward_zero() {
        let mut replay = ReplayBuffer::new(32, 1, 1);
        for step in 0..20u32 {
            let obs = [100.0 + step as f32];
            let next = [obs[0] + 1.0];
            let t = Transition {
                actor: 0,
                episode: 0,
                step,
                obs: &obs,
                action: &[0.5],
                next_obs: &next,
                r_g: 3.0,
                r_ub: 3.0,
                env_reward: 7.0,
                terminal: false,
            };
            replay.push(t).unwrap();
        }
        let d = demos(&[6, 4]);
        let expert = ExpertTransitions::build(&d, &Selection::all(&d), 6).unwrap();
        let mut batch = Batch::default();
        sample(&replay, &expert, &mut ChaCha8Rng::seed_from_u64(2), 16, &mut batch).unwrap();
        assert_eq!(batch.size, 32);
        assert!(batch.obs[..16].iter().all(|&o| o >= 100.0), "agent rows first");
        assert!(batch.obs[16..].iter().all(|&o| o < 100.0), "then the expert's");
        assert!(batch.reward.iter().all(|&r| r == 0.0));
        // Expert episode 1 (4 steps) terminated: its last transition's successor is terminal.
        for (o, nd) in batch.obs[16..].iter().zip(&batch.not_done[16..]) {
            assert_eq!(*nd, if *o == 12.0 { 0.0 } else { 1.0 }, "obs {o}");
        }
    }

    use crate::config::{Algo, LearnerConfig, RewardSource, Variant};
    use crate::learner::tests::nudged;
    use crate::learner::Learner;
    use crate::sac::tests::{forward64, sample64, tiny_sac_config, HIGH, LOW};
    use rand_distr::{Distribution, StandardNormal};

    const OBS: usize = 3;
    const ACT: usize = 2;
    /// Agent rows, and as many expert rows.
    const HALF: usize = 3;

    /// A tiny IQ-Learn learner (box `[-1, 3] x [-0.5, 0.5]`, temperature 0.05) and a minibatch of
    /// [`sample`]'s layout: 3 agent rows, then 3 expert rows, one of each terminal.
    fn tiny_iq(value_loss: ValueLoss) -> (Learner, Batch) {
        let cfg = LearnerConfig {
            reward_source: RewardSource::Emd,
            variant: Variant::IqLearn,
            batch_size: HALF,
            iq_learn: IqLearnConfig { value_loss, temperature: 0.05, ..IqLearnConfig::default() },
            ..tiny_sac_config()
        };
        let learner = Learner::new(&cfg, OBS, ACT).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut batch = Batch::default();
        for j in 0..2 * HALF {
            let obs: Vec<f32> = (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
            let action = [rng.random_range(-1.0..3.0), rng.random_range(-0.5..0.5)];
            let next: Vec<f32> = (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
            batch.push(&obs, &action, &next, 0.0, 0.0, if j % HALF == 1 { 0.0 } else { 1.0 });
        }
        (learner, batch)
    }

    /// The learner's next standard normals as the critic step draws them: the target's sample at
    /// `s'`, then the step's own at `s`.
    fn noises(learner: &Learner) -> (Vec<f32>, Vec<f32>) {
        let mut rng = learner.rng.clone();
        let mut draw =
            || -> Vec<f32> { (0..2 * HALF * ACT).map(|_| StandardNormal.sample(&mut rng)).collect() };
        (draw(), draw())
    }

    /// The whole critic loss from the networks, in f64.
    fn loss_from_networks(
        learner: &Learner,
        critic: &MlpGroup,
        batch: &Batch,
        y: &[f64],
        eps: &[f32],
    ) -> f64 {
        let n = batch.size;
        let mut q = vec![0.0; 4 * n];
        let mut log_pi = vec![0.0; n];
        for j in 0..n {
            let sa = &batch.obs_action[j * (OBS + ACT)..(j + 1) * (OBS + ACT)];
            let s = &batch.obs[j * OBS..(j + 1) * OBS];
            let head = forward64(&learner.actor, 0, s);
            let (a, lp) = sample64(&head, &eps[j * ACT..(j + 1) * ACT], &LOW, &HIGH);
            let sa_pi: Vec<f32> = s.iter().copied().chain(a.iter().map(|&v| v as f32)).collect();
            log_pi[j] = lp;
            for c in 0..2 {
                q[c * 2 * n + j] = forward64(critic, c, sa)[0];
                q[c * 2 * n + n + j] = forward64(critic, c, &sa_pi)[0];
            }
        }
        loss64(&q, &log_pi, y, HALF, &learner.cfg.iq_learn, 0.05, 0.9)
    }

    /// `gamma (1 - d) (min Q'(s', a') - alpha log pi(a'|s'))` by hand.
    fn targets_by_hand(learner: &Learner, batch: &Batch, eps: &[f32]) -> Vec<f64> {
        (0..batch.size)
            .map(|j| {
                let s = &batch.next_obs[j * OBS..(j + 1) * OBS];
                let head = forward64(&learner.actor, 0, s);
                let (a, lp) = sample64(&head, &eps[j * ACT..(j + 1) * ACT], &LOW, &HIGH);
                let sa: Vec<f32> = s.iter().copied().chain(a.iter().map(|&v| v as f32)).collect();
                let q = forward64(&learner.critic_target, 0, &sa)[0]
                    .min(forward64(&learner.critic_target, 1, &sa)[0]);
                0.9 * batch.not_done[j] as f64 * (q - 0.05 * lp)
            })
            .collect()
    }

    fn critic_step(learner: &mut Learner, batch: &Batch) -> (IqTerms, Grads, Vec<f32>) {
        let y = learner.targets(batch).unwrap().y_g;
        let cfg = learner.cfg.iq_learn.clone();
        let ones = crate::mlp::ones_row(4 * HALF).unwrap();
        let mut grad = Vec::new();
        let (terms, grads) = critic_gradients(
            &learner.critic,
            &learner.actor,
            &learner.cfg.sac.head(),
            &learner.bounds_for_tests(),
            batch,
            &y,
            (&cfg, 0.05, 0.9),
            &ones,
            &mut learner.rng,
            &mut grad,
        )
        .unwrap();
        (terms, grads, y)
    }

    #[test]
    fn the_critic_loss_of_a_tiny_network_matches_a_hand_computation_and_its_gradient_finite_differences() {
        for value_loss in [ValueLoss::V0, ValueLoss::Value, ValueLoss::ValueExpert] {
            let (mut learner, batch) = tiny_iq(value_loss);
            let (eps_next, eps_now) = noises(&learner);
            let y_hand = targets_by_hand(&learner, &batch, &eps_next);
            let (terms, grads, y) = critic_step(&mut learner, &batch);
            for (got, want) in y.iter().zip(&y_hand) {
                assert!((*got as f64 - want).abs() < 1e-4 * (1.0 + want.abs()), "target {got} vs {want}");
            }
            let want = loss_from_networks(&learner, &learner.critic, &batch, &y_hand, &eps_now);
            assert!(
                (terms.total as f64 - want).abs() < 1e-4 * (1.0 + want.abs()),
                "{value_loss:?}: {terms:?} vs {want}"
            );
            // Every critic parameter: the targets are constants, the sampled actions the actor's.
            let flat: Vec<Vec<f32>> =
                grads.iter().flat_map(|(w, b)| [to_host(w).unwrap(), to_host(b).unwrap()]).collect();
            let h = 1e-3;
            for (p, g) in flat.iter().enumerate() {
                for (i, gi) in g.iter().enumerate() {
                    let at = |d: f32| {
                        loss_from_networks(
                            &learner,
                            &nudged(&learner.critic, p, i, d),
                            &batch,
                            &y_hand,
                            &eps_now,
                        )
                    };
                    let fd = (at(h) - at(-h)) / (2.0 * h as f64);
                    assert!(
                        (fd - *gi as f64).abs() <= 2e-3 + 2e-2 * gi.abs() as f64,
                        "{value_loss:?} param {p}[{i}]: fd {fd} vs {gi}"
                    );
                }
            }
        }
    }

    #[test]
    fn an_update_keeps_the_temperature_fixed_and_steps_the_actor_at_its_own_rate() {
        let (mut learner, batch) = tiny_iq(ValueLoss::V0);
        assert_eq!(learner.actor_opt.hyper.lr, 3e-5, "the authors' actor learning rate");
        let (critic_before, actor_before) =
            (learner.critic.deep_clone().unwrap(), learner.actor.deep_clone().unwrap());
        for _ in 0..3 {
            assert!(learner.update_on_batch(&batch).unwrap());
        }
        let alpha = learner.temperature.as_ref().unwrap().alpha();
        assert!((alpha - 0.05).abs() < 1e-7, "the temperature moved: {alpha}");
        let moved = |a: &MlpGroup, b: &MlpGroup| {
            a.named_params()
                .iter()
                .zip(b.named_params())
                .any(|((_, x), (_, y))| to_host(x).unwrap() != to_host(y).unwrap())
        };
        assert!(moved(&critic_before, &learner.critic) && moved(&actor_before, &learner.actor));
        let m = learner.metrics().unwrap();
        assert!(m.critic_loss.is_some_and(f32::is_finite) && m.entropy.is_some(), "{m:?}");
    }

    #[test]
    fn iq_learn_needs_sac_and_says_so() {
        let cfg = LearnerConfig { variant: Variant::IqLearn, ..LearnerConfig::default() };
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("iq-learn") && err.contains("algo"), "{err}");
        let bad = LearnerConfig {
            algo: Algo::Sac,
            variant: Variant::IqLearn,
            iq_learn: IqLearnConfig { divergence_alpha: 0.0, ..IqLearnConfig::default() },
            ..LearnerConfig::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("iq_learn.divergence_alpha"));
    }
}
