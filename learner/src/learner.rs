//! The learner: TD3 (sfujim's design) with the CEMD critic loss, over hand-written candle passes.
//!
//! One [`Learner::update`] is one critic step on a uniformly sampled minibatch; every
//! `policy_delay`-th update also makes the actor step and the Polyak target updates.

use candle_core::{Device, Tensor};
use cemd_proto::policy::{PolicyNet, PolicySpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::config::{LearnerConfig, LossWeights, RewardSource};
use crate::kernels::{to_host, Activation, AdamHyper, AdamStep, Polyak};
use crate::loss::{critic_loss, CriticTerms, Targets};
use crate::metrics::{MetricsWindow, UpdateMetrics};
use crate::mlp::{ones_row, Grads, MlpGroup};
use crate::replay::{Batch, ReplayBuffer, RewardField};
use crate::LearnerError;

/// Adam state over the parameters of one network group (moments as flat host buffers).
#[derive(Debug, Clone)]
pub(crate) struct Adam {
    pub hyper: AdamHyper,
    pub step: u64,
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    fn new(net: &MlpGroup, lr: f32, cfg: &LearnerConfig) -> Self {
        let sizes: Vec<usize> = net.named_params().iter().map(|(_, t)| t.elem_count()).collect();
        Self {
            hyper: AdamHyper { lr, beta1: cfg.adam_beta1, beta2: cfg.adam_beta2, eps: cfg.adam_eps },
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// One step: every parameter tensor of `net` is updated in place.
    fn apply(&mut self, net: &MlpGroup, grads: &Grads) -> candle_core::Result<()> {
        self.step += 1;
        let grads = grads.iter().flat_map(|(dw, db)| [dw, db]);
        let params = net.named_params();
        for (((_, p), g), (m, v)) in params.iter().zip(grads).zip(self.m.iter_mut().zip(self.v.iter_mut())) {
            let op = AdamStep {
                hyper: self.hyper,
                t: self.step,
                m: m.as_mut_slice().into(),
                v: v.as_mut_slice().into(),
            };
            p.inplace_op2(g, &op)?;
        }
        Ok(())
    }
}

fn polyak(target: &MlpGroup, online: &MlpGroup, tau: f32) -> candle_core::Result<()> {
    for ((_, t), (_, o)) in target.named_params().iter().zip(online.named_params()) {
        t.inplace_op2(o, &Polyak(tau))?;
    }
    Ok(())
}

/// Expert demonstrations for the BC-error metric.
struct ExpertDemos {
    obs: Tensor,
    actions: Vec<f32>,
}

/// TD3 + CEMD learner.
pub struct Learner {
    pub(crate) cfg: LearnerConfig,
    weights: LossWeights,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) actor: MlpGroup,
    pub(crate) actor_target: MlpGroup,
    pub(crate) critic: MlpGroup,
    pub(crate) critic_target: MlpGroup,
    pub(crate) actor_opt: Adam,
    pub(crate) critic_opt: Adam,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) num_updates: u64,
    window: MetricsWindow,
    expert: Option<ExpertDemos>,
    /// A row of ones for bias gradients; preallocated.
    ones: Tensor,
    /// Reused host buffers.
    batch: Batch,
    scratch: Scratch,
}

#[derive(Default)]
pub(crate) struct Scratch {
    next_obs: Vec<f32>,
    next_obs_action: Vec<f32>,
    obs_action: Vec<f32>,
    d_q: Vec<f32>,
    d_action: Vec<f32>,
}

impl Learner {
    /// A fresh learner; all weights are drawn from the RNG seeded by `cfg.seed`.
    pub fn new(cfg: &LearnerConfig, obs_dim: usize, act_dim: usize) -> Result<Self, LearnerError> {
        cfg.validate()?;
        crate::allocator::keep_freed_memory();
        if obs_dim == 0 || act_dim == 0 {
            return Err(LearnerError::Shape(format!(
                "obs_dim {obs_dim} and act_dim {act_dim} must be positive"
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let dims = |input: usize, hidden: &[usize], output: usize| {
            let mut d = vec![input];
            d.extend(hidden);
            d.push(output);
            d
        };
        let actor = MlpGroup::new(
            &mut rng,
            1,
            &dims(obs_dim, &cfg.actor_hidden, act_dim),
            Activation::TanhScale(cfg.max_action),
        )?;
        let critic = MlpGroup::new(
            &mut rng,
            2,
            &dims(obs_dim + act_dim, &cfg.critic_hidden, 1),
            Activation::Identity,
        )?;
        let ones = ones_row(2 * cfg.batch_size.max(1))?;
        Ok(Self {
            weights: cfg.loss_weights(),
            obs_dim,
            act_dim,
            actor_target: actor.deep_clone()?,
            critic_target: critic.deep_clone()?,
            actor_opt: Adam::new(&actor, cfg.actor_lr, cfg),
            critic_opt: Adam::new(&critic, cfg.critic_lr, cfg),
            actor,
            critic,
            rng,
            num_updates: 0,
            window: MetricsWindow::default(),
            expert: None,
            ones,
            batch: Batch::default(),
            scratch: Scratch::default(),
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }

    pub fn loss_weights(&self) -> LossWeights {
        self.weights
    }

    /// Critic updates made so far.
    pub fn num_updates(&self) -> u64 {
        self.num_updates
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    fn reward_field(&self) -> RewardField {
        match self.cfg.reward_source {
            RewardSource::Emd => RewardField::Greedy,
            RewardSource::Env => RewardField::Env,
        }
    }

    /// One critic update on a minibatch from `replay`; the actor and targets follow every
    /// `policy_delay` updates.
    pub fn update(&mut self, replay: &ReplayBuffer) -> Result<(), LearnerError> {
        if replay.obs_dim() != self.obs_dim || replay.act_dim() != self.act_dim {
            return Err(LearnerError::Shape(format!(
                "replay holds obs {} / act {}, the learner expects {} / {}",
                replay.obs_dim(),
                replay.act_dim(),
                self.obs_dim,
                self.act_dim
            )));
        }
        let n_step = (self.weights.lambda_lb > 0.0).then_some((self.weights.n_step, self.cfg.gamma));
        let mut batch = std::mem::take(&mut self.batch);
        let field = self.reward_field();
        let sampled = replay.sample_into(&mut self.rng, self.cfg.batch_size, field, n_step, &mut batch);
        let result = sampled.map_err(LearnerError::from).and_then(|()| self.update_on_batch(&batch));
        self.batch = batch;
        result
    }

    /// The update on a given minibatch (what [`Learner::update`] does after sampling).
    pub fn update_on_batch(&mut self, batch: &Batch) -> Result<(), LearnerError> {
        self.num_updates += 1;
        let terms = self.critic_step(batch)?;
        self.window.add_critic(&terms);
        if self.num_updates.is_multiple_of(self.cfg.policy_delay) {
            let actor_loss = self.actor_step(batch)?;
            self.window.add_actor(actor_loss);
            polyak(&self.critic_target, &self.critic, self.cfg.tau)?;
            polyak(&self.actor_target, &self.actor, self.cfg.tau)?;
        }
        Ok(())
    }

    /// The TD targets: `min(Q1', Q2')(s', pi'(s') + clipped noise)` for the one-step targets and, with
    /// the lower bound, at the n-step bootstrap observations (one stacked forward pass for both).
    fn targets(&mut self, batch: &Batch) -> Result<Targets, LearnerError> {
        let (b, o, a) = (batch.size, self.obs_dim, self.act_dim);
        let with_lb = self.weights.lambda_lb > 0.0;
        let s = &mut self.scratch;
        s.next_obs.clear();
        s.next_obs.extend_from_slice(&batch.next_obs);
        if with_lb {
            s.next_obs.extend_from_slice(&batch.lb_obs);
        }
        let m = s.next_obs.len() / o;
        let next = Tensor::from_slice(&s.next_obs, (m, o), &Device::Cpu)?;
        let next_action = to_host(self.actor_target.forward(&next)?.output())?;

        let max = self.cfg.max_action;
        let (sigma, clip) = (self.cfg.policy_noise * max, self.cfg.noise_clip * max);
        s.next_obs_action.clear();
        for (row, act) in s.next_obs.chunks_exact(o).zip(next_action.chunks_exact(a)) {
            s.next_obs_action.extend_from_slice(row);
            for &x in act {
                let noise: f32 = StandardNormal.sample(&mut self.rng);
                s.next_obs_action.push((x + (noise * sigma).clamp(-clip, clip)).clamp(-max, max));
            }
        }
        let next_sa = Tensor::from_slice(&s.next_obs_action, (m, o + a), &Device::Cpu)?;
        let q_next = to_host(self.critic_target.forward(&next_sa)?.output())?;
        let min_q: Vec<f32> = (0..m).map(|j| q_next[j].min(q_next[m + j])).collect();

        let gamma = self.cfg.gamma;
        let one_step =
            |r: &[f32]| -> Vec<f32> { (0..b).map(|j| r[j] + gamma * batch.not_done[j] * min_q[j]).collect() };
        Ok(Targets {
            y_g: one_step(&batch.reward),
            y_ub: (self.weights.lambda_ub > 0.0).then(|| one_step(&batch.r_ub)),
            y_lb: with_lb
                .then(|| (0..b).map(|j| batch.lb_return[j] + batch.lb_discount[j] * min_q[b + j]).collect()),
        })
    }

    fn critic_step(&mut self, batch: &Batch) -> Result<CriticTerms, LearnerError> {
        let targets = self.targets(batch)?;
        let sa =
            Tensor::from_slice(&batch.obs_action, (batch.size, self.obs_dim + self.act_dim), &Device::Cpu)?;
        let (terms, grads) =
            critic_gradients(&self.critic, &sa, &targets, &self.weights, &self.ones, &mut self.scratch.d_q)?;
        self.critic_opt.apply(&self.critic, &grads)?;
        Ok(terms)
    }

    fn actor_step(&mut self, batch: &Batch) -> Result<f32, LearnerError> {
        let (loss, grads) = actor_gradients(
            &self.actor,
            &self.critic,
            &batch.obs,
            (self.obs_dim, self.act_dim),
            &self.ones,
            &mut self.scratch,
        )?;
        self.actor_opt.apply(&self.actor, &grads)?;
        Ok(loss)
    }

    /// The deterministic action for one observation.
    pub fn act(&self, obs: &[f32]) -> Result<Vec<f32>, LearnerError> {
        if obs.len() != self.obs_dim {
            return Err(LearnerError::Shape(format!(
                "observation has {} values, expected {}",
                obs.len(),
                self.obs_dim
            )));
        }
        let x = Tensor::from_slice(obs, (1, self.obs_dim), &Device::Cpu)?;
        Ok(to_host(self.actor.forward(&x)?.output())?)
    }

    /// Demonstrations (`obs` `[N, obs_dim]`, `actions` `[N, act_dim]`, row-major) for the BC-error metric.
    pub fn set_expert_demos(&mut self, obs: &[f32], actions: &[f32]) -> Result<(), LearnerError> {
        let n = obs.len() / self.obs_dim;
        if n == 0 || obs.len() != n * self.obs_dim || actions.len() != n * self.act_dim {
            return Err(LearnerError::Shape(format!(
                "expert demos: {} obs values and {} action values do not form N x {} and N x {} (N > 0)",
                obs.len(),
                actions.len(),
                self.obs_dim,
                self.act_dim
            )));
        }
        self.expert = Some(ExpertDemos {
            obs: Tensor::from_slice(obs, (n, self.obs_dim), &Device::Cpu)?,
            actions: actions.to_vec(),
        });
        Ok(())
    }

    /// BC error: MSE between `policy(s_expert)` and `a_expert` (paper Fig. 3).
    pub fn bc_error(&self) -> Result<Option<f32>, LearnerError> {
        let Some(expert) = &self.expert else { return Ok(None) };
        let pi = to_host(self.actor.forward(&expert.obs)?.output())?;
        let se: f32 = pi.iter().zip(&expert.actions).map(|(p, a)| (p - a) * (p - a)).sum();
        Ok(Some(se / pi.len() as f32))
    }

    /// Averages over the updates since the last call (and the BC error of the current policy).
    pub fn metrics(&mut self) -> Result<UpdateMetrics, LearnerError> {
        let bc = self.bc_error()?;
        Ok(self.window.take(self.num_updates, bc, &self.weights))
    }

    /// The actor as a proto policy network.
    pub fn policy(&self) -> Result<PolicyNet, LearnerError> {
        let spec = PolicySpec {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            hidden: self.cfg.actor_hidden.clone(),
            max_action: vec![self.cfg.max_action; self.act_dim],
        };
        let layers = self
            .actor
            .layers
            .iter()
            .map(|d| Ok((to_host(&d.weight)?, to_host(&d.bias)?)))
            .collect::<Result<Vec<_>, candle_core::Error>>()?;
        Ok(PolicyNet::from_layers(spec, layers)?)
    }

    /// The broadcast payload: the actor's weights as proto safetensors bytes with `version`.
    pub fn export_policy(&self, version: u64) -> Result<Vec<u8>, LearnerError> {
        Ok(self.policy()?.to_safetensors(version))
    }
}

/// The critic loss on rows `sa` (`[B, obs + act]`) and its gradient w.r.t. every critic parameter.
pub(crate) fn critic_gradients(
    critic: &MlpGroup,
    sa: &Tensor,
    targets: &Targets,
    weights: &LossWeights,
    ones: &Tensor,
    d_q: &mut Vec<f32>,
) -> Result<(CriticTerms, Grads), LearnerError> {
    let b = sa.dim(0)?;
    let cache = critic.forward(sa)?;
    let q = to_host(cache.output())?;
    let terms = critic_loss(&q, targets, weights, d_q);
    let d_q = Tensor::from_slice(d_q, (critic.groups, b, 1), &Device::Cpu)?;
    let (grads, _) = critic.backward(&cache, &d_q, ones, true, false)?;
    let grads = grads.ok_or_else(|| LearnerError::Shape("critic backward returned no gradients".into()))?;
    Ok((terms, grads))
}

/// The deterministic policy gradient: the actor loss `-mean Q1(s, pi(s))` on observation rows `obs`
/// and its gradient w.r.t. every actor parameter (through critic 1, whose weights stay untouched).
pub(crate) fn actor_gradients(
    actor: &MlpGroup,
    critic: &MlpGroup,
    obs: &[f32],
    (o, a): (usize, usize),
    ones: &Tensor,
    s: &mut Scratch,
) -> Result<(f32, Grads), LearnerError> {
    let b = obs.len() / o;
    let obs_t = Tensor::from_slice(obs, (b, o), &Device::Cpu)?;
    let actor_cache = actor.forward(&obs_t)?;
    let pi = to_host(actor_cache.output())?;
    s.obs_action.clear();
    for (row, act) in obs.chunks_exact(o).zip(pi.chunks_exact(a)) {
        s.obs_action.extend_from_slice(row);
        s.obs_action.extend_from_slice(act);
    }
    let q1 = critic.group(0)?;
    let sa = Tensor::from_slice(&s.obs_action, (b, o + a), &Device::Cpu)?;
    let critic_cache = q1.forward(&sa)?;
    let q = to_host(critic_cache.output())?;
    let loss = -q.iter().sum::<f32>() / b as f32;
    let d_q = Tensor::full(-1.0 / b as f32, (1, b, 1), &Device::Cpu)?;
    let (_, d_sa) = q1.backward(&critic_cache, &d_q, ones, false, true)?;
    let d_sa =
        d_sa.ok_or_else(|| LearnerError::Shape("critic backward returned no input gradient".into()))?;
    let d_sa = to_host(&d_sa)?;
    s.d_action.clear();
    for row in d_sa.chunks_exact(o + a) {
        s.d_action.extend_from_slice(&row[o..]);
    }
    let d_pi = Tensor::from_slice(&s.d_action, (1, b, a), &Device::Cpu)?;
    let (grads, _) = actor.backward(&actor_cache, &d_pi, ones, true, false)?;
    let grads = grads.ok_or_else(|| LearnerError::Shape("actor backward returned no gradients".into()))?;
    Ok((loss, grads))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    const OBS: usize = 3;
    const ACT: usize = 2;
    const B: usize = 5;

    fn tiny() -> (MlpGroup, MlpGroup, Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let actor = MlpGroup::new(&mut rng, 1, &[OBS, 6, 5, ACT], Activation::TanhScale(1.5)).unwrap();
        let critic = MlpGroup::new(&mut rng, 2, &[OBS + ACT, 6, 5, 1], Activation::Identity).unwrap();
        let obs: Vec<f32> = (0..B * OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
        let sa: Vec<f32> = (0..B * (OBS + ACT)).map(|_| rng.random_range(-1.0..1.0)).collect();
        (actor, critic, obs, sa)
    }

    /// Every parameter of `net` with its value nudged by `delta` at flat index `i` of parameter `p`.
    fn nudged(net: &MlpGroup, p: usize, i: usize, delta: f32) -> MlpGroup {
        let mut out = net.deep_clone().unwrap();
        let (l, is_bias) = (p / 2, p % 2 == 1);
        let t = if is_bias { &out.layers[l].bias } else { &out.layers[l].weight };
        let mut v = to_host(t).unwrap();
        v[i] += delta;
        let new = Tensor::from_vec(v, t.shape(), &Device::Cpu).unwrap();
        if is_bias {
            out.layers[l].bias = new;
        } else {
            out.layers[l].weight = new;
        }
        out
    }

    /// Compares analytic gradients with central finite differences over every parameter.
    fn check_fd(net: &MlpGroup, grads: &Grads, loss: impl Fn(&MlpGroup) -> f32, what: &str) {
        let flat: Vec<Vec<f32>> =
            grads.iter().flat_map(|(w, b)| [to_host(w).unwrap(), to_host(b).unwrap()]).collect();
        let eps = 1e-3;
        let mut checked = 0;
        for (p, g) in flat.iter().enumerate() {
            for (i, gi) in g.iter().enumerate() {
                let fd = (loss(&nudged(net, p, i, eps)) - loss(&nudged(net, p, i, -eps))) / (2.0 * eps);
                assert!(
                    (fd - gi).abs() <= 2e-3 + 2e-2 * gi.abs(),
                    "{what}: param {p} index {i}: fd {fd} vs analytic {gi}"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, net.num_params());
    }

    fn critic_fd(weights: LossWeights) {
        let (_, critic, _, sa) = tiny();
        let sa = Tensor::from_slice(&sa, (B, OBS + ACT), &Device::Cpu).unwrap();
        let ones = ones_row(B).unwrap();
        let q = to_host(critic.forward(&sa).unwrap().output()).unwrap();
        // Lower bounds straddling the critics' values: some Q above, some below (away from the kink).
        let y_lb: Vec<f32> =
            (0..B).map(|j| (q[j] + q[B + j]) / 2.0 + if j % 2 == 0 { 0.4 } else { -0.4 }).collect();
        let targets = Targets {
            y_g: (0..B).map(|j| j as f32 * 0.3 - 0.5).collect(),
            y_ub: (weights.lambda_ub > 0.0).then(|| (0..B).map(|j| 1.0 - j as f32 * 0.2).collect()),
            y_lb: (weights.lambda_lb > 0.0).then_some(y_lb),
        };
        let mut buf = Vec::new();
        let (terms, grads) = critic_gradients(&critic, &sa, &targets, &weights, &ones, &mut buf).unwrap();
        if weights.lambda_lb > 0.0 {
            assert!(terms.l_lb > 0.0, "the straddling bounds must put some Q below");
        }
        let loss = |net: &MlpGroup| {
            let q = to_host(net.forward(&sa).unwrap().output()).unwrap();
            critic_loss(&q, &targets, &weights, &mut Vec::new()).total
        };
        check_fd(&critic, &grads, loss, &format!("critic {weights:?}"));
    }

    #[test]
    fn critic_gradient_of_l_g_matches_finite_differences() {
        critic_fd(LossWeights { lambda_ub: 0.0, lambda_lb: 0.0, n_step: 1 });
    }

    #[test]
    fn critic_gradient_of_l_gub_matches_finite_differences() {
        critic_fd(LossWeights { lambda_ub: 1.0, lambda_lb: 0.0, n_step: 1 });
    }

    #[test]
    fn critic_gradient_of_l_lb_matches_finite_differences() {
        critic_fd(LossWeights { lambda_ub: 0.0, lambda_lb: 1.0, n_step: 6 });
        critic_fd(LossWeights { lambda_ub: 0.15, lambda_lb: 0.15, n_step: 6 });
    }

    #[test]
    fn actor_gradient_matches_finite_differences() {
        let (actor, critic, obs, _) = tiny();
        let ones = ones_row(B).unwrap();
        let (loss0, grads) =
            actor_gradients(&actor, &critic, &obs, (OBS, ACT), &ones, &mut Scratch::default()).unwrap();
        let loss = |net: &MlpGroup| {
            actor_gradients(net, &critic, &obs, (OBS, ACT), &ones, &mut Scratch::default()).unwrap().0
        };
        assert_eq!(loss(&actor), loss0);
        check_fd(&actor, &grads, loss, "actor");
    }

    #[test]
    fn candle_actor_equals_proto_forward() {
        let cfg = LearnerConfig { max_action: 2.0, ..LearnerConfig::default() };
        let learner = Learner::new(&cfg, 15, 3).unwrap();
        let bytes = learner.export_policy(7).unwrap();
        let (net, version) = PolicyNet::from_safetensors(&bytes).unwrap();
        assert_eq!(version, 7);
        assert_eq!(net.spec().max_action, vec![2.0; 3]);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..20 {
            let obs: Vec<f32> = (0..15).map(|_| rng.random_range(-3.0..3.0)).collect();
            let candle = learner.act(&obs).unwrap();
            let mut proto = [0.0; 3];
            net.act(&obs, &mut proto).unwrap();
            for (c, p) in candle.iter().zip(&proto) {
                assert!((c - p).abs() < 1e-5, "candle {candle:?} vs proto {proto:?}");
            }
        }
    }
}
