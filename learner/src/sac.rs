//! Soft actor-critic (Haarnoja et al. 2018, the version with twin critics and a learned
//! temperature; CleanRL's `sac_continuous_action.py`): the learner's second RL base beside TD3.
//!
//! What differs from TD3, and lives here:
//! - the actor is a tanh-Gaussian policy: its network outputs a mean and a raw log std per action
//!   dimension ([`TanhGaussian`], shared with the actors that sample from it);
//! - the TD target is soft: `y = r + gamma (1 - d) (min Q'(s', a') - alpha log pi(a'|s'))` with
//!   `a'` sampled from the current policy (SAC has no target actor and no smoothing noise);
//! - the actor minimises `mean(alpha log pi(a|s) - min(Q1, Q2)(s, a))` through the
//!   reparameterised sample `a = squash(mean + std eps)`;
//! - the temperature minimises `mean(-alpha (log pi(a|s) + target_entropy))` over `log alpha`.
//!
//! The replay, the CEMD critic loss (`crate::loss`), the rate limiter, checkpoints and guards are
//! TD3's. Every update makes one critic, one actor and one temperature step and moves the target
//! critics (Haarnoja's schedule; TD3's `policy_delay` does not apply). The CEMD terms keep their
//! shape with the soft value at their bootstrap states; the n-step returns sum the stored rewards
//! alone (no entropy bonus inside the walk).

use candle_core::{Device, Tensor};
use cemd_proto::action_bounds::ActionBox;
use cemd_proto::policy::TanhGaussian;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::kernels::{to_host, AdamHyper};
use crate::mlp::{Grads, MlpGroup};
use crate::LearnerError;

/// SAC's own hyperparameters; the learning rates of actor and critics, `gamma`, `tau` and the batch
/// size are the learner's (`LearnerConfig`: 3e-4, 0.99, 0.005 and 256, Haarnoja's values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Learn the temperature so that the policy's entropy tracks `target_entropy` (true, the
    /// default); false keeps `alpha = init_temperature` throughout.
    pub autotune: bool,
    /// `alpha` at the start (1.0: CleanRL's `log_alpha = 0`, SB3's `ent_coef = "auto"`).
    pub init_temperature: f32,
    /// Adam learning rate of `log alpha` (Haarnoja: 3e-4).
    pub temperature_lr: f32,
    /// The entropy the temperature steers the policy to; absent: `-act_dim` (Haarnoja's heuristic).
    pub target_entropy: Option<f32>,
    /// The policy's log std is `tanh(raw)` rescaled onto `[log_std_min, log_std_max]` (CleanRL's
    /// -5 and 2): smooth, bounded, never clipped to a flat gradient.
    pub log_std_min: f32,
    pub log_std_max: f32,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            autotune: true,
            init_temperature: 1.0,
            temperature_lr: 3e-4,
            target_entropy: None,
            log_std_min: -5.0,
            log_std_max: 2.0,
        }
    }
}

impl SacConfig {
    pub fn head(&self) -> TanhGaussian {
        TanhGaussian { log_std_min: self.log_std_min, log_std_max: self.log_std_max }
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.init_temperature.is_finite() && self.init_temperature > 0.0) {
            return Err(format!(
                "sac.init_temperature must be finite and > 0, got {}",
                self.init_temperature
            ));
        }
        if !(self.temperature_lr.is_finite() && self.temperature_lr >= 0.0) {
            return Err(format!("sac.temperature_lr must be finite and >= 0, got {}", self.temperature_lr));
        }
        if self.target_entropy.is_some_and(|h| !h.is_finite()) {
            return Err("sac.target_entropy must be finite".into());
        }
        self.head().validate().map_err(|e| format!("sac: {e}"))
    }
}

/// The learned temperature `alpha = exp(log_alpha)` and its Adam state (a scalar parameter).
#[derive(Debug, Clone)]
pub struct Temperature {
    pub log_alpha: f32,
    pub target_entropy: f32,
    pub autotune: bool,
    pub hyper: AdamHyper,
    pub step: u64,
    pub m: f32,
    pub v: f32,
}

impl Temperature {
    pub fn new(cfg: &SacConfig, act_dim: usize, adam: (f32, f32, f32)) -> Self {
        let (beta1, beta2, eps) = adam;
        Self {
            log_alpha: cfg.init_temperature.ln(),
            target_entropy: cfg.target_entropy.unwrap_or(-(act_dim as f32)),
            autotune: cfg.autotune,
            hyper: AdamHyper { lr: cfg.temperature_lr, beta1, beta2, eps },
            step: 0,
            m: 0.0,
            v: 0.0,
        }
    }

    /// A temperature held at `alpha` (no tuning), as IQ-Learn's authors run SAC.
    pub fn fixed(alpha: f32, act_dim: usize, adam: (f32, f32, f32)) -> Self {
        let cfg = SacConfig { autotune: false, init_temperature: alpha, ..SacConfig::default() };
        Self::new(&cfg, act_dim, adam)
    }

    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp()
    }

    /// The temperature loss `-alpha (mean log pi + target_entropy)` and its gradient w.r.t.
    /// `log alpha` (the same expression: `d alpha / d log alpha = alpha`).
    pub fn loss_and_grad(&self, mean_log_prob: f32) -> (f32, f32) {
        let loss = -self.alpha() * (mean_log_prob + self.target_entropy);
        (loss, loss)
    }

    /// One Adam step on `log alpha` (a no-op without autotune); returns the loss.
    pub fn update(&mut self, mean_log_prob: f32) -> f32 {
        let (loss, g) = self.loss_and_grad(mean_log_prob);
        if !self.autotune || !g.is_finite() {
            return loss;
        }
        self.step += 1;
        let corrections = self.hyper.corrections(self.step);
        self.hyper.step(corrections, &mut self.log_alpha, g, &mut self.m, &mut self.v);
        loss
    }
}

/// A batch of reparameterised samples of the policy, with what the backward pass needs.
#[derive(Debug, Clone, Default)]
pub struct Squashed {
    /// `[B, a]`, inside the action box.
    pub actions: Vec<f32>,
    /// `[B]`: `log pi(action | s)` with the tanh and box correction.
    pub log_prob: Vec<f32>,
    /// `[B, a]`: `tanh(u)`, the pre-box squashed action.
    y: Vec<f32>,
    /// `[B, a]`: the std and the standard-normal noise of each dimension.
    std: Vec<f32>,
    eps: Vec<f32>,
    /// `[B, a]`: `tanh(raw log std)`.
    t: Vec<f32>,
}

/// Samples every row of the head `out` (`[B, 2a]`: means, then raw log stds) with noise from `rng`.
pub fn sample(head: &TanhGaussian, bounds: &ActionBox, out: &[f32], rng: &mut ChaCha8Rng) -> Squashed {
    let noise: Vec<f32> = (0..out.len() / 2).map(|_| StandardNormal.sample(rng)).collect();
    sample_with(head, bounds, out, &noise)
}

/// [`sample`] with given noise (`[B, a]`).
pub fn sample_with(head: &TanhGaussian, bounds: &ActionBox, out: &[f32], noise: &[f32]) -> Squashed {
    let a = bounds.dim();
    let (scale, center) = (bounds.half_range(), bounds.center());
    let b = out.len() / (2 * a);
    let mut s = Squashed {
        actions: Vec::with_capacity(b * a),
        log_prob: Vec::with_capacity(b),
        y: Vec::with_capacity(b * a),
        std: Vec::with_capacity(b * a),
        eps: noise.to_vec(),
        t: Vec::with_capacity(b * a),
    };
    for (row, eps) in out.chunks_exact(2 * a).zip(noise.chunks_exact(a)) {
        let (mean, raw) = row.split_at(a);
        let mut log_prob = 0.0;
        for i in 0..a {
            let d = head.squash(mean[i], raw[i], eps[i], scale[i], center[i]);
            s.actions.push(d.action);
            s.y.push(d.y);
            s.std.push(d.std);
            s.t.push(raw[i].tanh());
            log_prob += d.log_prob;
        }
        s.log_prob.push(log_prob);
    }
    s
}

/// Back-propagates `d_action` (`[B, a]`, w.r.t. the boxed actions) and `d_log_prob` (`[B]`) through
/// the squashed sample to the head's outputs (`[B, 2a]`: means, then raw log stds).
pub fn backward(
    head: &TanhGaussian,
    bounds: &ActionBox,
    s: &Squashed,
    d_action: &[f32],
    d_log_prob: &[f32],
) -> Vec<f32> {
    let a = bounds.dim();
    let scale = bounds.half_range();
    let half_span = 0.5 * (head.log_std_max - head.log_std_min);
    let mut d_out = Vec::with_capacity(2 * s.actions.len());
    for (j, &dl) in d_log_prob.iter().enumerate() {
        let mut d_raw = Vec::with_capacity(a);
        for (i, &scale) in scale.iter().enumerate() {
            let k = j * a + i;
            let (y, std, eps, t) = (s.y[k], s.std[k], s.eps[k], s.t[k]);
            // log pi's tanh term is -ln(scale (1 - y^2) + 1e-6); its derivative w.r.t. y:
            let jac = scale * (1.0 - y * y) + 1e-6;
            let d_y = scale * d_action[k] + dl * 2.0 * scale * y / jac;
            let d_u = d_y * (1.0 - y * y);
            d_out.push(d_u);
            // u = mean + std eps, std = exp(log_std), and log pi holds -log_std directly.
            let d_log_std = d_u * std * eps - dl;
            d_raw.push(d_log_std * half_span * (1.0 - t * t));
        }
        d_out.extend(d_raw);
    }
    // Rows were written as [d_mean(a), d_raw(a)] each.
    d_out
}

/// The deterministic action of every row of the head (`[B, 2a]`): the squashed mean.
pub fn mean_actions(bounds: &ActionBox, out: &[f32]) -> Vec<f32> {
    let a = bounds.dim();
    let (scale, center) = (bounds.half_range(), bounds.center());
    out.chunks_exact(2 * a)
        .flat_map(|row| {
            row[..a].iter().zip(&scale).zip(&center).map(|((m, s), c)| m.tanh() * s + c).collect::<Vec<_>>()
        })
        .collect()
}

/// What one SAC actor step computed.
pub struct ActorStep {
    /// `mean(alpha log pi - min(Q1, Q2))`.
    pub loss: f32,
    pub grads: Grads,
    /// `mean log pi` of the step's samples: the temperature's input, minus the entropy.
    pub mean_log_prob: f32,
}

/// The SAC actor loss on observation rows `obs` and its gradient w.r.t. every actor parameter,
/// through both critics (the smaller per row; their weights stay untouched).
#[allow(clippy::too_many_arguments)]
pub fn actor_gradients(
    actor: &MlpGroup,
    critic: &MlpGroup,
    head: &TanhGaussian,
    bounds: &ActionBox,
    obs: &[f32],
    o: usize,
    alpha: f32,
    ones: &Tensor,
    rng: &mut ChaCha8Rng,
) -> Result<ActorStep, LearnerError> {
    let a = bounds.dim();
    let b = obs.len() / o;
    let obs_t = Tensor::from_slice(obs, (b, o), &Device::Cpu)?;
    let actor_cache = actor.forward(&obs_t)?;
    let out = to_host(actor_cache.output())?;
    let s = sample(head, bounds, &out, rng);
    let mut sa = Vec::with_capacity(b * (o + a));
    for (row, act) in obs.chunks_exact(o).zip(s.actions.chunks_exact(a)) {
        sa.extend_from_slice(row);
        sa.extend_from_slice(act);
    }
    let sa = Tensor::from_slice(&sa, (b, o + a), &Device::Cpu)?;
    let critic_cache = critic.forward(&sa)?;
    let q = to_host(critic_cache.output())?;
    let inv_b = 1.0 / b as f32;
    // dL/dQ_c is -1/B on the critic that is the smaller for the row, 0 on the other.
    let mut d_q = vec![0.0f32; 2 * b];
    let mut loss = 0.0;
    for j in 0..b {
        let c = if q[j] <= q[b + j] { 0 } else { 1 };
        d_q[c * b + j] = -inv_b;
        loss += (alpha * s.log_prob[j] - q[c * b + j]) * inv_b;
    }
    let d_q = Tensor::from_vec(d_q, (2, b, 1), &Device::Cpu)?;
    let (_, d_sa) = critic.backward(&critic_cache, &d_q, ones, false, true)?;
    let d_sa = to_host(
        &d_sa.ok_or_else(|| LearnerError::Shape("critic backward returned no input gradient".into()))?,
    )?;
    let mut d_action = vec![0.0f32; b * a];
    for rows in d_sa.chunks_exact(b * (o + a)) {
        for (j, row) in rows.chunks_exact(o + a).enumerate() {
            for (d, v) in d_action[j * a..(j + 1) * a].iter_mut().zip(&row[o..]) {
                *d += v;
            }
        }
    }
    let d_log_prob = vec![alpha * inv_b; b];
    let d_out = backward(head, bounds, &s, &d_action, &d_log_prob);
    let d_out = Tensor::from_vec(d_out, (1, b, 2 * a), &Device::Cpu)?;
    let (grads, _) = actor.backward(&actor_cache, &d_out, ones, true, false)?;
    let grads = grads.ok_or_else(|| LearnerError::Shape("actor backward returned no gradients".into()))?;
    let mean_log_prob = s.log_prob.iter().sum::<f32>() * inv_b;
    Ok(ActorStep { loss, grads, mean_log_prob })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::{Algo, LearnerConfig, RewardSource};
    use crate::learner::Learner;
    use crate::replay::Batch;
    use cemd_proto::action_bounds::ActionBounds;
    use rand::{Rng, SeedableRng};

    const OBS: usize = 3;
    const ACT: usize = 2;
    const B: usize = 4;

    /// SAC on the env's reward, the box `[-1, 3] x [-0.5, 0.5]` ([`LOW`], [`HIGH`]), small networks,
    /// gamma 0.9 and alpha 0.37 (IQ-Learn's tests start from it too).
    pub(crate) fn tiny_sac_config() -> LearnerConfig {
        LearnerConfig {
            algo: Algo::Sac,
            reward_source: RewardSource::Env,
            seed: 5,
            batch_size: B,
            actor_hidden: vec![5],
            critic_hidden: vec![6],
            gamma: 0.9,
            action_bounds: ActionBounds::PerDimension { low: vec![-1.0, -0.5], high: vec![3.0, 0.5] },
            sac: SacConfig { init_temperature: 0.37, ..Default::default() },
            ..Default::default()
        }
    }

    /// A SAC learner of [`tiny_sac_config`].
    fn tiny_sac() -> Learner {
        Learner::new(&tiny_sac_config(), OBS, ACT).unwrap()
    }

    /// Group `g` of `net` on one input row, by hand in f64 (ReLU hidden layers, identity output).
    pub(crate) fn forward64(net: &MlpGroup, g: usize, x: &[f32]) -> Vec<f64> {
        let mut h: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let n = net.layers.len();
        for (l, layer) in net.layers.iter().enumerate() {
            let (i, o) = (net.dims[l], net.dims[l + 1]);
            let w = to_host(&layer.weight).unwrap();
            let b = to_host(&layer.bias).unwrap();
            let mut y: Vec<f64> = (0..o).map(|k| b[g * o + k] as f64).collect();
            for (r, hv) in h.iter().enumerate() {
                for (k, yk) in y.iter_mut().enumerate() {
                    *yk += hv * w[g * i * o + r * o + k] as f64;
                }
            }
            if l + 1 < n {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            h = y;
        }
        h
    }

    /// The squashed sample and its log density by hand: CleanRL's `get_action` in f64.
    pub(crate) fn sample64(head: &[f64], eps: &[f32], low: &[f64], high: &[f64]) -> (Vec<f64>, f64) {
        let a = eps.len();
        let mut action = Vec::with_capacity(a);
        let mut log_prob = 0.0;
        for i in 0..a {
            let (scale, center) = ((high[i] - low[i]) / 2.0, (high[i] + low[i]) / 2.0);
            let log_std = -5.0 + 0.5 * 7.0 * (head[a + i].tanh() + 1.0);
            let std = log_std.exp();
            let u = head[i] + std * eps[i] as f64;
            let y = u.tanh();
            action.push(center + scale * y);
            // Normal(mean, std).log_prob(u) minus log(scale (1 - y^2) + 1e-6).
            let z = (u - head[i]) / std;
            log_prob += -0.5 * z * z - std.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
            log_prob -= (scale * (1.0 - y * y) + 1e-6).ln();
        }
        (action, log_prob)
    }

    pub(crate) const LOW: [f64; 2] = [-1.0, -0.5];
    pub(crate) const HIGH: [f64; 2] = [3.0, 0.5];

    fn random_rows(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    #[test]
    fn the_soft_critic_target_matches_a_hand_computation() {
        let mut learner = tiny_sac();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let batch = Batch {
            size: B,
            obs: random_rows(&mut rng, B * OBS),
            obs_action: random_rows(&mut rng, B * (OBS + ACT)),
            next_obs: random_rows(&mut rng, B * OBS),
            reward: vec![0.5, -1.0, 2.0, 0.0],
            r_ub: vec![0.0; B],
            not_done: vec![1.0, 0.0, 1.0, 1.0],
            ..Batch::default()
        };
        // The noise the target draws: B x ACT standard normals from the learner's RNG, in order.
        let mut noise_rng = learner.rng.clone();
        let eps: Vec<f32> = (0..B * ACT).map(|_| StandardNormal.sample(&mut noise_rng)).collect();
        let targets = learner.targets(&batch).unwrap();
        for j in 0..B {
            let s = &batch.next_obs[j * OBS..(j + 1) * OBS];
            let head = forward64(&learner.actor, 0, s);
            let (a, log_prob) = sample64(&head, &eps[j * ACT..(j + 1) * ACT], &LOW, &HIGH);
            let sa: Vec<f32> = s.iter().copied().chain(a.iter().map(|&v| v as f32)).collect();
            let q = forward64(&learner.critic_target, 0, &sa)[0]
                .min(forward64(&learner.critic_target, 1, &sa)[0]);
            let want = batch.reward[j] as f64 + 0.9 * batch.not_done[j] as f64 * (q - 0.37 * log_prob);
            let got = targets.y_g[j] as f64;
            assert!((got - want).abs() < 1e-4 * (1.0 + want.abs()), "row {j}: {got} against {want}");
        }
    }

    /// The actor loss `mean(alpha log pi - min(Q1, Q2))` by hand, for given actor weights and noise.
    fn actor_loss64(actor: &MlpGroup, critic: &MlpGroup, obs: &[f32], eps: &[f32], alpha: f64) -> f64 {
        let b = obs.len() / OBS;
        let mut total = 0.0;
        for j in 0..b {
            let s = &obs[j * OBS..(j + 1) * OBS];
            let head = forward64(actor, 0, s);
            let (a, log_prob) = sample64(&head, &eps[j * ACT..(j + 1) * ACT], &LOW, &HIGH);
            let sa: Vec<f32> = s.iter().copied().chain(a.iter().map(|&v| v as f32)).collect();
            let q = forward64(critic, 0, &sa)[0].min(forward64(critic, 1, &sa)[0]);
            total += alpha * log_prob - q;
        }
        total / b as f64
    }

    #[test]
    fn the_actor_loss_and_its_gradient_match_a_hand_computation_and_finite_differences() {
        let learner = tiny_sac();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let obs = random_rows(&mut rng, B * OBS);
        let alpha = 0.37f32;
        let mut step_rng = ChaCha8Rng::seed_from_u64(77);
        let eps: Vec<f32> = {
            let mut r = step_rng.clone();
            (0..B * ACT).map(|_| StandardNormal.sample(&mut r)).collect()
        };
        let bounds = learner.bounds_for_tests();
        let step = actor_gradients(
            &learner.actor,
            &learner.critic,
            &learner.config().sac.head(),
            &bounds,
            &obs,
            OBS,
            alpha,
            &crate::mlp::ones_row(64).unwrap(),
            &mut step_rng,
        )
        .unwrap();
        let want = actor_loss64(&learner.actor, &learner.critic, &obs, &eps, alpha as f64);
        assert!((step.loss as f64 - want).abs() < 1e-4 * (1.0 + want.abs()), "{} against {want}", step.loss);
        // Every actor parameter: central differences of the hand-computed loss.
        let h = 1e-3f32;
        let mut checked = 0;
        for (p, (dw, db)) in step.grads.iter().enumerate() {
            for (is_bias, grad) in [(false, dw), (true, db)] {
                let grad = to_host(grad).unwrap();
                for (i, &g) in grad.iter().enumerate() {
                    let nudged = |delta: f32| {
                        let mut net = learner.actor.deep_clone().unwrap();
                        let t = if is_bias { &mut net.layers[p].bias } else { &mut net.layers[p].weight };
                        let mut v = to_host(t).unwrap();
                        v[i] += delta;
                        *t = Tensor::from_vec(v, t.shape(), &Device::Cpu).unwrap();
                        actor_loss64(&net, &learner.critic, &obs, &eps, alpha as f64)
                    };
                    let fd = (nudged(h) - nudged(-h)) / (2.0 * h as f64);
                    assert!(
                        (g as f64 - fd).abs() < 2e-3 * (1.0 + fd.abs()),
                        "layer {p} {} {i}: analytic {g}, finite difference {fd}",
                        if is_bias { "bias" } else { "weight" }
                    );
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, learner.actor.num_params());
    }

    #[test]
    fn the_squash_backward_matches_finite_differences_of_actions_and_log_density() {
        let head = TanhGaussian { log_std_min: -5.0, log_std_max: 2.0 };
        let bounds = ActionBox::new(vec![-1.0, -0.5], vec![3.0, 0.5]).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let out: Vec<f32> = (0..B * 2 * ACT).map(|_| rng.random_range(-1.5..1.5)).collect();
        let noise: Vec<f32> = (0..B * ACT).map(|_| StandardNormal.sample(&mut rng)).collect();
        let w_action: Vec<f32> = (0..B * ACT).map(|_| rng.random_range(-1.0..1.0)).collect();
        let w_log_prob: Vec<f32> = (0..B).map(|_| rng.random_range(-1.0..1.0)).collect();
        // L = sum w_a . action + sum w_l log pi, in f64 by hand.
        let loss = |out: &[f32]| -> f64 {
            (0..B)
                .map(|j| {
                    let row: Vec<f64> =
                        out[j * 2 * ACT..(j + 1) * 2 * ACT].iter().map(|&v| v as f64).collect();
                    let (a, lp) = sample64(&row, &noise[j * ACT..(j + 1) * ACT], &LOW, &HIGH);
                    let dot: f64 = a.iter().zip(&w_action[j * ACT..]).map(|(a, w)| a * *w as f64).sum();
                    dot + w_log_prob[j] as f64 * lp
                })
                .sum()
        };
        let s = sample_with(&head, &bounds, &out, &noise);
        let grad = backward(&head, &bounds, &s, &w_action, &w_log_prob);
        for (k, &g) in grad.iter().enumerate() {
            let h = 1e-3f32;
            let mut plus = out.clone();
            plus[k] += h;
            let mut minus = out.clone();
            minus[k] -= h;
            let fd = (loss(&plus) - loss(&minus)) / (2.0 * h as f64);
            assert!((g as f64 - fd).abs() < 1e-3 * (1.0 + fd.abs()), "output {k}: {g} against {fd}");
        }
    }

    #[test]
    fn the_temperature_rises_when_the_entropy_is_below_its_target_and_falls_above() {
        let cfg = SacConfig { init_temperature: 0.5, temperature_lr: 0.01, ..Default::default() };
        // Target entropy -act_dim = -2: mean log pi 3 is an entropy of -3, below the target.
        let mut t = Temperature::new(&cfg, 2, (0.9, 0.999, 1e-8));
        assert_eq!(t.target_entropy, -2.0);
        let (loss, grad) = t.loss_and_grad(3.0);
        assert!((loss - -0.5 * (3.0 - 2.0)).abs() < 1e-6 && (grad - loss).abs() < 1e-9);
        t.update(3.0);
        // Adam's first step moves by the learning rate, against the gradient's sign.
        assert!((t.log_alpha - (0.5f32.ln() + 0.01)).abs() < 1e-6, "{}", t.log_alpha);
        let mut t = Temperature::new(&cfg, 2, (0.9, 0.999, 1e-8));
        t.update(0.0);
        assert!((t.log_alpha - (0.5f32.ln() - 0.01)).abs() < 1e-6, "{}", t.log_alpha);
        let mut fixed = Temperature::new(&SacConfig { autotune: false, ..cfg }, 2, (0.9, 0.999, 1e-8));
        fixed.update(3.0);
        assert_eq!(fixed.alpha(), 0.5f32.ln().exp());
    }

    #[test]
    fn sac_exports_a_tanh_gaussian_policy_that_acts_as_the_learner_does() {
        let learner = tiny_sac();
        let policy = learner.policy().unwrap();
        assert!(policy.is_stochastic());
        let (policy, _) = cemd_proto::policy::PolicyNet::from_safetensors(&policy.to_safetensors(3)).unwrap();
        let obs = [0.2, -0.7, 0.9];
        let mut acted = [0.0f32; ACT];
        policy.act(&obs, &mut acted).unwrap();
        let want = learner.act(&obs).unwrap();
        for (a, w) in acted.iter().zip(&want) {
            assert!((a - w).abs() < 1e-5, "{acted:?} against {want:?}");
        }
        let head = forward64(&learner.actor, 0, &obs);
        for i in 0..ACT {
            let mean = (LOW[i] + HIGH[i]) / 2.0 + (HIGH[i] - LOW[i]) / 2.0 * head[i].tanh();
            assert!((want[i] as f64 - mean).abs() < 1e-5, "the squashed mean");
        }
    }

    #[test]
    fn sac_is_refused_for_bc_and_a_bad_log_std_range_is_refused() {
        let bc = LearnerConfig { algo: Algo::Sac, variant: crate::Variant::Bc, ..Default::default() };
        assert!(bc.validate().unwrap_err().to_string().contains("bc"));
        let range = SacConfig { log_std_min: 1.0, log_std_max: -1.0, ..Default::default() };
        let bad = LearnerConfig { algo: Algo::Sac, sac: range, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("log_std_min"));
    }
}
