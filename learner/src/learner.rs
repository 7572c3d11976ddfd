//! The learner: TD3 (sfujim's design) or SAC ([`crate::sac`]) with the CEMD critic loss, over
//! hand-written candle passes.
//!
//! One [`Learner::update`] is one critic step on a minibatch drawn by the config's method
//! ([`crate::methods`]: uniform replay for CEMD); with TD3 every `policy_delay`-th update also makes
//! the actor step and the Polyak target updates, with SAC every update makes the actor and
//! temperature steps and moves the target critics. BC's update is one regression step of the actor
//! instead.

use candle_core::{Device, Tensor};
use cemd_proto::action_bounds::ActionBox;
use cemd_proto::policy::{PolicyKind, PolicyNet, PolicySpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::config::{Algo, ConfigError, LearnerConfig, LossWeights};
use crate::guard::{Blowup, StepGuard};
use crate::kernels::{to_host, Activation, AdamHyper, AdamStep, Polyak};
use crate::loss::{critic_loss, CriticTerms, Targets};
use crate::methods::dac::Dac;
use crate::methods::expert::ExpertTransitions;
use crate::methods::{bc, iq_learn, Method, Objective};
use crate::metrics::{MetricsWindow, UpdateMetrics};
use crate::mlp::{ones_row, Grads, MlpGroup};
use crate::replay::{Batch, ReplayBuffer};
use crate::sac::{self, Temperature};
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
    /// The observation width the networks see: `obs_dim`, plus DAC's absorbing-state indicator.
    pub(crate) net_obs_dim: usize,
    pub(crate) act_dim: usize,
    /// The task's action box: the actor's outputs span it, target actions are clamped to it.
    bounds: ActionBox,
    /// Per action dimension, the target smoothing noise's std and clip: `policy_noise` and
    /// `noise_clip` times the dimension's half range.
    target_noise: Vec<(f32, f32)>,
    pub(crate) actor: MlpGroup,
    pub(crate) actor_target: MlpGroup,
    pub(crate) critic: MlpGroup,
    pub(crate) critic_target: MlpGroup,
    pub(crate) actor_opt: Adam,
    pub(crate) critic_opt: Adam,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) num_updates: u64,
    /// Steps the guard kept off the weights (a whole update, or its actor step), in total and in a row.
    pub(crate) skipped_updates: u64,
    skipped_in_a_row: u64,
    window: MetricsWindow,
    expert: Option<ExpertDemos>,
    /// How minibatches are drawn and what an update optimises.
    method: Method,
    /// The expert's transitions, for the methods that sample them.
    expert_data: Option<ExpertTransitions>,
    /// DAC's discriminator and its optimiser.
    pub(crate) dac: Option<Dac>,
    /// SAC's temperature (`algo = "sac"`); its actor is a tanh-Gaussian head.
    pub(crate) temperature: Option<Temperature>,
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
    bc_obs: Vec<f32>,
    bc_actions: Vec<f32>,
    actor_obs: Vec<f32>,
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
        let bounds = cfg
            .action_bounds
            .to_box(act_dim)
            .map_err(|e| ConfigError::Invalid(format!("action_bounds: {e}")))?;
        let target_noise =
            bounds.half_range().iter().map(|h| (cfg.policy_noise * h, cfg.noise_clip * h)).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let method = Method::of(cfg);
        let net_obs_dim = obs_dim + method.extra_obs_dims();
        let dims = |input: usize, hidden: &[usize], output: usize| {
            let mut d = vec![input];
            d.extend(hidden);
            d.push(output);
            d
        };
        // TD3's actor ends in the box's tanh; SAC's gives a mean and a raw log std per dimension.
        let (actor_out, actor_activation) = match cfg.algo {
            Algo::Td3 => (act_dim, Activation::tanh_onto(&bounds)),
            Algo::Sac => (2 * act_dim, Activation::Identity),
        };
        let actor =
            MlpGroup::new(&mut rng, 1, &dims(net_obs_dim, &cfg.actor_hidden, actor_out), actor_activation)?;
        let critic = MlpGroup::new(
            &mut rng,
            2,
            &dims(net_obs_dim + act_dim, &cfg.critic_hidden, 1),
            Activation::Identity,
        )?;
        let dac = match method {
            Method::Dac => {
                let adam = (cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps);
                Some(Dac::new(&cfg.dac, obs_dim, act_dim, adam, &mut rng)?)
            }
            _ => None,
        };
        let adam = (cfg.adam_beta1, cfg.adam_beta2, cfg.adam_eps);
        let temperature = (cfg.algo == Algo::Sac).then(|| match &method {
            Method::IqLearn { config } => Temperature::fixed(config.temperature, act_dim, adam),
            _ => Temperature::new(&cfg.sac, act_dim, adam),
        });
        // Bias gradients need a row of ones as long as the longest pass: IQ-Learn's critic runs
        // over 4 x batch_size rows (agent and expert rows, each with its data and sampled action).
        let ones = ones_row((4 * cfg.batch_size).max(cfg.bc.batch_size).max(1))?;
        // BC trains the actor alone, at its own learning rate; IQ-Learn's actor has its own too.
        let actor_lr = match &method {
            Method::Bc => cfg.bc.lr,
            Method::IqLearn { config } => config.actor_lr,
            _ => cfg.actor_lr,
        };
        Ok(Self {
            weights: cfg.loss_weights(),
            obs_dim,
            net_obs_dim,
            act_dim,
            bounds,
            target_noise,
            actor_target: actor.deep_clone()?,
            critic_target: critic.deep_clone()?,
            actor_opt: Adam::new(&actor, actor_lr, cfg),
            critic_opt: Adam::new(&critic, cfg.critic_lr, cfg),
            actor,
            critic,
            rng,
            num_updates: 0,
            skipped_updates: 0,
            skipped_in_a_row: 0,
            window: MetricsWindow::default(),
            expert: None,
            method,
            expert_data: None,
            dac,
            temperature,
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

    /// Updates (or their actor steps) the guard skipped so far: their loss or gradient was not
    /// finite or above `max_loss` / `max_grad_norm`.
    pub fn skipped_updates(&self) -> u64 {
        self.skipped_updates
    }

    fn guard(&self) -> StepGuard {
        StepGuard { max_loss: self.cfg.max_loss, max_grad_norm: self.cfg.max_grad_norm }
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    #[cfg(test)]
    pub(crate) fn bounds_for_tests(&self) -> ActionBox {
        self.bounds.clone()
    }

    /// The method this learner runs.
    pub fn method(&self) -> &Method {
        &self.method
    }

    /// One update: a critic update on a minibatch the method draws from `replay` (and the expert's
    /// transitions), the actor and targets following every `policy_delay` updates; for BC one
    /// regression step on expert pairs (`replay` unused). False when the guard skipped it (see
    /// [`Learner::update_on_batch`]).
    pub fn update(&mut self, replay: &ReplayBuffer) -> Result<bool, LearnerError> {
        if replay.obs_dim() != self.obs_dim || replay.act_dim() != self.act_dim {
            return Err(LearnerError::Shape(format!(
                "replay holds obs {} / act {}, the learner expects {} / {}",
                replay.obs_dim(),
                replay.act_dim(),
                self.obs_dim,
                self.act_dim
            )));
        }
        if self.method.objective() == Objective::Regression {
            return self.regression_update();
        }
        if let Some(dac) = &mut self.dac {
            // DAC: one discriminator update before each TD3 update.
            let expert = self.expert_data.as_ref().ok_or_else(|| {
                LearnerError::Method("DAC needs the expert's transitions (set the demonstrations)".into())
            })?;
            dac.update_discriminator(replay, expert, &mut self.rng)?;
        }
        let n_step = self.cfg.n_step_walk();
        let mut batch = std::mem::take(&mut self.batch);
        let sampled = self.method.sample(
            replay,
            self.expert_data.as_ref(),
            &mut self.rng,
            self.cfg.batch_size,
            n_step,
            &mut batch,
        );
        let relabelled = match &self.dac {
            Some(dac) => sampled.and_then(|()| dac.relabel(&mut batch)),
            None => sampled,
        };
        let result = relabelled.and_then(|()| self.update_on_batch(&batch));
        self.batch = batch;
        result
    }

    /// BC's update: one Adam step of the actor on the regression loss of `bc.batch_size` expert
    /// pairs ([`bc`]); no critic, no targets. False when the guard skipped it.
    pub fn regression_update(&mut self) -> Result<bool, LearnerError> {
        let expert = self.expert_data.as_ref().ok_or_else(|| {
            LearnerError::Method("BC needs the expert's pairs (set the demonstrations)".into())
        })?;
        let s = &mut self.scratch;
        bc::sample(expert, &mut self.rng, self.cfg.bc.batch_size, &mut s.bc_obs, &mut s.bc_actions);
        let (loss, grads) = regression_gradients(
            &self.actor,
            &s.bc_obs,
            &s.bc_actions,
            self.obs_dim,
            &self.ones,
            &mut s.d_action,
        )?;
        if let Err(blowup) = self.guard().check("actor", loss, &grads)? {
            self.skipped(blowup)?;
            return Ok(false);
        }
        self.actor_opt.apply(&self.actor, &grads)?;
        self.num_updates += 1;
        self.skipped_in_a_row = 0;
        self.window.add_actor(loss);
        Ok(true)
    }

    /// The expert's transitions (and pairs) that the method samples; they must fit the learner.
    pub fn set_expert_transitions(&mut self, expert: ExpertTransitions) -> Result<(), LearnerError> {
        if expert.obs_dim() != self.obs_dim || expert.act_dim() != self.act_dim {
            return Err(LearnerError::Shape(format!(
                "expert transitions of obs {} / act {} for a learner of {} / {}",
                expert.obs_dim(),
                expert.act_dim(),
                self.obs_dim,
                self.act_dim
            )));
        }
        self.expert_data = Some(expert);
        Ok(())
    }

    /// The update on a given minibatch (what [`Learner::update`] does after sampling). True when
    /// it was made (counted in [`Learner::num_updates`]). A critic step that the guard refuses skips
    /// the whole update and returns false; a refused actor step is skipped alone (the critic step
    /// and the target updates stand). Both count in [`Learner::skipped_updates`]; past
    /// `max_skipped_in_a_row` updates in a row with a skip, the learner fails with
    /// [`LearnerError::Diverged`].
    pub fn update_on_batch(&mut self, batch: &Batch) -> Result<bool, LearnerError> {
        crate::denormals::flush_denormals();
        let terms = match self.critic_step(batch)? {
            Ok(terms) => terms,
            Err(blowup) => {
                self.skipped(blowup)?;
                return Ok(false);
            }
        };
        self.num_updates += 1;
        self.window.add_critic(&terms);
        let mut actor_skipped = None;
        // SAC: an actor step and the critics' Polyak step every update, and no target actor.
        let sac = self.temperature.is_some();
        if sac || self.num_updates.is_multiple_of(self.cfg.policy_delay) {
            match self.actor_step(batch)? {
                Ok(actor_loss) => self.window.add_actor(actor_loss),
                Err(blowup) => actor_skipped = Some(blowup),
            }
            polyak(&self.critic_target, &self.critic, self.cfg.tau)?;
            if !sac {
                polyak(&self.actor_target, &self.actor, self.cfg.tau)?;
            }
        }
        match actor_skipped {
            Some(blowup) => self.skipped(blowup)?,
            None => self.skipped_in_a_row = 0,
        }
        Ok(true)
    }

    /// Counts a step the guard refused; too many in a row end the run.
    fn skipped(&mut self, blowup: Blowup) -> Result<(), LearnerError> {
        self.skipped_updates += 1;
        self.skipped_in_a_row += 1;
        // Logged at the 1st, 2nd, 4th, 8th, ... skip: a run that keeps skipping is not drowned.
        if self.skipped_updates.is_power_of_two() {
            tracing::warn!(reason = %blowup, skipped = self.skipped_updates, "skipping an update");
        }
        if self.skipped_in_a_row >= self.cfg.max_skipped_in_a_row {
            return Err(LearnerError::Diverged { count: self.skipped_in_a_row, last: blowup });
        }
        Ok(())
    }

    /// The TD targets: `min(Q1', Q2')(s', pi'(s') + clipped noise)` for TD3, the soft value
    /// `min(Q1', Q2')(s', a') - alpha log pi(a'|s')` with `a' ~ pi(s')` for SAC, at the one-step
    /// successors and, with an n-step walk (the lower bound's, or `L_g`'s with `td_n_step`), at its
    /// bootstrap observations (one stacked forward pass for both).
    pub(crate) fn targets(&mut self, batch: &Batch) -> Result<Targets, LearnerError> {
        let (b, o, a) = (batch.size, self.net_obs_dim, self.act_dim);
        let with_walk = self.cfg.n_step_walk().is_some();
        let s = &mut self.scratch;
        s.next_obs.clear();
        s.next_obs.extend_from_slice(&batch.next_obs);
        if with_walk {
            s.next_obs.extend_from_slice(&batch.lb_obs);
        }
        let m = s.next_obs.len() / o;
        let next = Tensor::from_slice(&s.next_obs, (m, o), &Device::Cpu)?;
        let (next_action, log_prob) = match &self.temperature {
            None => (self.smoothed_target_actions(&next)?, None),
            Some(_) => {
                let out = to_host(self.actor.forward(&next)?.output())?;
                let sample = sac::sample(&self.cfg.sac.head(), &self.bounds, &out, &mut self.rng);
                (sample.actions, Some(sample.log_prob))
            }
        };
        let alpha = self.temperature.as_ref().map_or(0.0, Temperature::alpha);

        let s = &mut self.scratch;
        s.next_obs_action.clear();
        for (j, (row, act)) in s.next_obs.chunks_exact(o).zip(next_action.chunks_exact(a)).enumerate() {
            s.next_obs_action.extend_from_slice(row);
            // DAC's `max(0, mask)`: the absorbing state is always followed by action 0.
            if batch.next_absorbing.get(j).copied().unwrap_or(false) {
                s.next_obs_action.extend(std::iter::repeat_n(0.0, a));
            } else {
                s.next_obs_action.extend_from_slice(act);
            }
        }
        let next_sa = Tensor::from_slice(&s.next_obs_action, (m, o + a), &Device::Cpu)?;
        let q_next = to_host(self.critic_target.forward(&next_sa)?.output())?;
        let mut min_q: Vec<f32> = (0..m).map(|j| q_next[j].min(q_next[m + j])).collect();
        if let Some(log_prob) = log_prob {
            for (j, (q, lp)) in min_q.iter_mut().zip(log_prob).enumerate() {
                // The absorbing state's action is fixed: no entropy to pay for.
                if !batch.next_absorbing.get(j).copied().unwrap_or(false) {
                    *q -= alpha * lp;
                }
            }
        }

        let gamma = self.cfg.gamma;
        let one_step =
            |r: &[f32]| -> Vec<f32> { (0..b).map(|j| r[j] + gamma * batch.not_done[j] * min_q[j]).collect() };
        let n_step = || -> Vec<f32> {
            (0..b).map(|j| batch.lb_return[j] + batch.lb_discount[j] * min_q[b + j]).collect()
        };
        Ok(Targets {
            y_g: if self.cfg.td_n_step > 1 { n_step() } else { one_step(&batch.reward) },
            y_ub: (self.weights.lambda_ub > 0.0).then(|| one_step(&batch.r_ub)),
            y_lb: (self.weights.lambda_lb > 0.0).then(n_step),
        })
    }

    /// TD3's target actions: the target actor's, plus clipped smoothing noise per dimension (for a
    /// symmetric box `[-m, m]`: TD3's noise times m), clamped to the box.
    fn smoothed_target_actions(&mut self, next: &Tensor) -> Result<Vec<f32>, LearnerError> {
        let mut actions = to_host(self.actor_target.forward(next)?.output())?;
        for row in actions.chunks_exact_mut(self.act_dim) {
            for (i, (x, &(sigma, clip))) in row.iter_mut().zip(&self.target_noise).enumerate() {
                let noise: f32 = StandardNormal.sample(&mut self.rng);
                *x = self.bounds.clamp(i, *x + (noise * sigma).clamp(-clip, clip));
            }
        }
        Ok(actions)
    }

    /// The critic step, unless the guard refuses its loss or gradient (then nothing changes).
    fn critic_step(&mut self, batch: &Batch) -> Result<Result<CriticTerms, Blowup>, LearnerError> {
        let targets = self.targets(batch)?;
        let (terms, grads) = match &self.method {
            Method::IqLearn { config } => {
                let alpha = self.temperature.as_ref().map_or(0.0, Temperature::alpha);
                let (iq, grads) = iq_learn::critic_gradients(
                    &self.critic,
                    &self.actor,
                    &self.cfg.sac.head(),
                    &self.bounds,
                    batch,
                    &targets.y_g,
                    (config, alpha, self.cfg.gamma),
                    &self.ones,
                    &mut self.rng,
                    &mut self.scratch.d_q,
                )?;
                (
                    CriticTerms {
                        l_g: iq.total,
                        total: iq.total,
                        mean_q: iq.mean_q,
                        ..CriticTerms::default()
                    },
                    grads,
                )
            }
            _ => {
                let sa = Tensor::from_slice(
                    &batch.obs_action,
                    (batch.size, self.net_obs_dim + self.act_dim),
                    &Device::Cpu,
                )?;
                critic_gradients(
                    &self.critic,
                    &sa,
                    &targets,
                    &self.weights,
                    &self.ones,
                    &mut self.scratch.d_q,
                )?
            }
        };
        if let Err(blowup) = self.guard().check("critic", terms.total, &grads)? {
            return Ok(Err(blowup));
        }
        self.critic_opt.apply(&self.critic, &grads)?;
        Ok(Ok(terms))
    }

    /// The actor step, unless the guard refuses its loss or gradient (then nothing changes).
    fn actor_step(&mut self, batch: &Batch) -> Result<Result<f32, Blowup>, LearnerError> {
        let o = self.net_obs_dim;
        // DAC's actor loss skips the absorbing state's rows.
        let mut obs = std::mem::take(&mut self.scratch.actor_obs);
        obs.clear();
        if batch.absorbing.is_empty() {
            obs.extend_from_slice(&batch.obs);
        } else {
            for (row, &absorbing) in batch.obs.chunks_exact(o).zip(&batch.absorbing) {
                if !absorbing {
                    obs.extend_from_slice(row);
                }
            }
        }
        let mut mean_log_prob = None;
        let computed = if obs.is_empty() {
            None
        } else if let Some(temperature) = &self.temperature {
            let step = sac::actor_gradients(
                &self.actor,
                &self.critic,
                &self.cfg.sac.head(),
                &self.bounds,
                &obs,
                o,
                temperature.alpha(),
                &self.ones,
                &mut self.rng,
            );
            Some(step.map(|step| {
                mean_log_prob = Some(step.mean_log_prob);
                (step.loss, step.grads)
            }))
        } else {
            Some(actor_gradients(
                &self.actor,
                &self.critic,
                &obs,
                (o, self.act_dim),
                &self.ones,
                &mut self.scratch,
            ))
        };
        self.scratch.actor_obs = obs;
        let Some(computed) = computed else { return Ok(Ok(0.0)) };
        let (loss, mut grads) = computed?;
        if let Err(blowup) = self.guard().check("actor", loss, &grads)? {
            return Ok(Err(blowup));
        }
        if let (Some(temperature), Some(mean_log_prob)) = (&mut self.temperature, mean_log_prob) {
            // The temperature follows the entropy of the samples the actor step was taken on.
            temperature.update(mean_log_prob);
            self.window.add_entropy(-mean_log_prob, temperature.alpha());
        }
        if let Some(dac) = &self.dac {
            // DAC's schedule: the actor's learning rate halves every so many updates, its gradient
            // is clipped by global norm.
            let every = dac.config.actor_lr_halving_every;
            let halvings = self.num_updates.checked_div(every).map_or(0, |h| h.min(60) as i32);
            self.actor_opt.hyper.lr = self.cfg.actor_lr * 0.5f32.powi(halvings);
            clip_global_norm(&mut grads, dac.config.actor_grad_clip)?;
        }
        self.actor_opt.apply(&self.actor, &grads)?;
        Ok(Ok(loss))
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
        let x = Tensor::from_vec(self.net_input(obs), (1, self.net_obs_dim), &Device::Cpu)?;
        Ok(self.deterministic(to_host(self.actor.forward(&x)?.output())?))
    }

    /// The deterministic actions of the actor's raw outputs: TD3's as they are, SAC's squashed means.
    fn deterministic(&self, out: Vec<f32>) -> Vec<f32> {
        match self.cfg.algo {
            Algo::Td3 => out,
            Algo::Sac => sac::mean_actions(&self.bounds, &out),
        }
    }

    /// Observation rows as the networks see them: DAC's indicator (0: a real state) appended.
    fn net_input(&self, obs: &[f32]) -> Vec<f32> {
        if self.net_obs_dim == self.obs_dim {
            return obs.to_vec();
        }
        let mut out = Vec::with_capacity(obs.len() / self.obs_dim * self.net_obs_dim);
        for row in obs.chunks_exact(self.obs_dim) {
            out.extend_from_slice(row);
            out.extend(std::iter::repeat_n(0.0, self.net_obs_dim - self.obs_dim));
        }
        out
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
            obs: Tensor::from_vec(self.net_input(obs), (n, self.net_obs_dim), &Device::Cpu)?,
            actions: actions.to_vec(),
        });
        Ok(())
    }

    /// BC error: MSE between `policy(s_expert)` and `a_expert` (paper Fig. 3).
    pub fn bc_error(&self) -> Result<Option<f32>, LearnerError> {
        let Some(expert) = &self.expert else { return Ok(None) };
        let pi = self.deterministic(to_host(self.actor.forward(&expert.obs)?.output())?);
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
        let kind = match self.cfg.algo {
            Algo::Td3 => PolicyKind::Deterministic,
            Algo::Sac => PolicyKind::TanhGaussian(self.cfg.sac.head()),
        };
        let spec =
            PolicySpec::with_box(self.obs_dim, self.cfg.actor_hidden.clone(), &self.bounds).with_kind(kind);
        // The exported policy sees real states only: DAC's indicator input (always 0 there) and its
        // weights are left out.
        let layers = self
            .actor
            .layers
            .iter()
            .enumerate()
            .map(|(l, d)| {
                let weight = if l == 0 { d.weight.narrow(1, 0, self.obs_dim)? } else { d.weight.clone() };
                Ok((to_host(&weight)?, to_host(&d.bias)?))
            })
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

/// Scales `grads` down so their global L2 norm is at most `max_norm`.
fn clip_global_norm(grads: &mut Grads, max_norm: f32) -> Result<(), LearnerError> {
    let mut sq = 0.0f64;
    for (w, b) in grads.iter() {
        for t in [w, b] {
            sq += t.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
    }
    let norm = sq.sqrt() as f32;
    if norm > max_norm {
        let scale = (max_norm / norm) as f64;
        for (w, b) in grads.iter_mut() {
            *w = w.affine(scale, 0.0)?;
            *b = b.affine(scale, 0.0)?;
        }
    }
    Ok(())
}

/// BC's loss on expert pairs (`obs` `[B, obs_dim]`, `actions` `[B, act_dim]`) and its gradient
/// w.r.t. every actor parameter.
pub(crate) fn regression_gradients(
    actor: &MlpGroup,
    obs: &[f32],
    actions: &[f32],
    obs_dim: usize,
    ones: &Tensor,
    d_pi: &mut Vec<f32>,
) -> Result<(f32, Grads), LearnerError> {
    let b = obs.len() / obs_dim;
    let obs_t = Tensor::from_slice(obs, (b, obs_dim), &Device::Cpu)?;
    let cache = actor.forward(&obs_t)?;
    let pi = to_host(cache.output())?;
    let loss = bc::loss(&pi, actions, d_pi);
    let d = Tensor::from_slice(d_pi, (1, b, actions.len() / b.max(1)), &Device::Cpu)?;
    let (grads, _) = actor.backward(&cache, &d, ones, true, false)?;
    let grads = grads.ok_or_else(|| LearnerError::Shape("actor backward returned no gradients".into()))?;
    Ok((loss, grads))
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
pub(crate) mod tests {
    use super::*;
    use cemd_proto::action_bounds::ActionBounds;
    use rand::Rng;

    const OBS: usize = 3;
    const ACT: usize = 2;
    const B: usize = 5;

    fn tiny() -> (MlpGroup, MlpGroup, Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let bounds = ActionBox::symmetric(1.5, ACT).unwrap();
        let actor = MlpGroup::new(&mut rng, 1, &[OBS, 6, 5, ACT], Activation::tanh_onto(&bounds)).unwrap();
        let critic = MlpGroup::new(&mut rng, 2, &[OBS + ACT, 6, 5, 1], Activation::Identity).unwrap();
        let obs: Vec<f32> = (0..B * OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
        let sa: Vec<f32> = (0..B * (OBS + ACT)).map(|_| rng.random_range(-1.0..1.0)).collect();
        (actor, critic, obs, sa)
    }

    /// Every parameter of `net` with its value nudged by `delta` at flat index `i` of parameter `p`.
    pub(crate) fn nudged(net: &MlpGroup, p: usize, i: usize, delta: f32) -> MlpGroup {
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

    /// Every parameter of the online networks and the Adam moments, flattened.
    fn state(l: &Learner) -> Vec<Vec<f32>> {
        let mut out: Vec<Vec<f32>> = Vec::new();
        for net in [&l.actor, &l.critic, &l.actor_target, &l.critic_target] {
            out.extend(net.named_params().iter().map(|(_, t)| to_host(t).unwrap()));
        }
        for opt in [&l.actor_opt, &l.critic_opt] {
            out.extend(opt.m.iter().chain(&opt.v).cloned());
        }
        out
    }

    fn all_finite(values: &[Vec<f32>]) -> bool {
        values.iter().flatten().all(|v| v.is_finite())
    }

    /// A minibatch of `B` rows whose first TD reward is `reward` (finite: replay takes it).
    fn poisoned_batch(reward: f32) -> Batch {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut uniform = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
        let mut batch = Batch {
            size: B,
            obs_action: uniform(B * (OBS + ACT)),
            obs: uniform(B * OBS),
            next_obs: uniform(B * OBS),
            reward: vec![1.0; B],
            r_ub: vec![1.0; B],
            not_done: vec![1.0; B],
            ..Batch::default()
        };
        batch.reward[0] = reward;
        batch
    }

    fn tiny_learner(cfg: LearnerConfig) -> Learner {
        let cfg = LearnerConfig {
            batch_size: B,
            actor_hidden: vec![6],
            critic_hidden: vec![6],
            policy_delay: 1,
            variant: crate::Variant::Cemd1,
            ..cfg
        };
        Learner::new(&cfg, OBS, ACT).unwrap()
    }

    #[test]
    fn l_g_learns_from_hand_computed_n_step_returns_with_td_n_step() {
        // One episode of 6 steps, rewards 1..=6, the last terminal; obs[0] = step.
        let mut replay = ReplayBuffer::new(16, OBS, ACT);
        let obs_of = |t: usize| [t as f32, 0.5, -0.5];
        for t in 0..6 {
            replay
                .push(crate::replay::Transition {
                    actor: 0,
                    episode: 0,
                    step: t as u32,
                    obs: &obs_of(t),
                    action: &[0.1, -0.1],
                    next_obs: &obs_of(t + 1),
                    r_g: (t + 1) as f32,
                    r_ub: 0.0,
                    env_reward: 0.0,
                    terminal: t == 5,
                })
                .unwrap();
        }
        let cfg = LearnerConfig { td_n_step: 3, gamma: 0.9, policy_noise: 0.0, ..Default::default() };
        let mut learner = tiny_learner(cfg);
        assert_eq!(learner.config().n_step_walk(), Some((3, 0.9)));
        let mut batch = Batch::default();
        let method = learner.method().clone();
        method.sample(&replay, None, &mut learner.rng, B, learner.cfg.n_step_walk(), &mut batch).unwrap();
        let targets = learner.targets(&batch).unwrap();
        assert!(targets.y_lb.is_none() && targets.y_ub.is_none(), "CEMD-1: L_g alone");
        // min(Q1', Q2')(s, pi'(s)) by hand for one observation.
        let v = |s: &[f32]| {
            let x = Tensor::from_slice(s, (1, OBS), &Device::Cpu).unwrap();
            let a = to_host(learner.actor_target.forward(&x).unwrap().output()).unwrap();
            let sa: Vec<f32> = s.iter().chain(&a).copied().collect();
            let sa = Tensor::from_slice(&sa, (1, OBS + ACT), &Device::Cpu).unwrap();
            let q = to_host(learner.critic_target.forward(&sa).unwrap().output()).unwrap();
            q[0].min(q[1])
        };
        for j in 0..B {
            let t = batch.obs[j * OBS] as usize;
            // Up to 3 rewards, stopping at the terminal step 5 (then no bootstrap).
            let k = 3.min(6 - t);
            let ret: f32 = (0..k).map(|i| 0.9f32.powi(i as i32) * (t + i + 1) as f32).sum();
            let want = if t + k == 6 { ret } else { ret + 0.9f32.powi(k as i32) * v(&obs_of(t + k)) };
            assert!((targets.y_g[j] - want).abs() < 1e-4, "step {t}: {} vs {want}", targets.y_g[j]);
        }
    }

    #[test]
    fn a_poisoned_batch_would_break_the_weights_and_the_guard_keeps_them_as_they_were() {
        for reward in [1e30, 3e38] {
            let mut learner = tiny_learner(LearnerConfig::default());
            learner.update_on_batch(&poisoned_batch(1.0)).unwrap();
            let before = state(&learner);

            // Unguarded, the same critic step poisons the weights or the Adam moments.
            let batch = poisoned_batch(reward);
            let targets = learner.targets(&batch).unwrap();
            let sa = Tensor::from_slice(&batch.obs_action, (B, OBS + ACT), &Device::Cpu).unwrap();
            let (critic, mut opt) = (learner.critic.deep_clone().unwrap(), learner.critic_opt.clone());
            let (terms, grads) =
                critic_gradients(&critic, &sa, &targets, &learner.weights, &learner.ones, &mut Vec::new())
                    .unwrap();
            opt.apply(&critic, &grads).unwrap();
            let unguarded: Vec<Vec<f32>> = critic
                .named_params()
                .iter()
                .map(|(_, t)| to_host(t).unwrap())
                .chain(opt.m.iter().chain(&opt.v).cloned())
                .collect();
            assert!(!terms.total.is_finite(), "reward {reward}: loss {}", terms.total);
            assert!(!all_finite(&unguarded), "reward {reward}: the unguarded step stays finite");

            // Guarded: skipped, counted, and every weight and moment is bit for bit the same.
            let updates = learner.num_updates();
            assert!(!learner.update_on_batch(&batch).unwrap(), "reward {reward}: the update was made");
            assert_eq!((learner.num_updates(), learner.skipped_updates()), (updates, 1));
            assert_eq!(state(&learner), before, "reward {reward}: the weights moved");
            assert!(all_finite(&before));
            assert!(learner.export_policy(2).is_ok(), "the policy exports (it is finite)");
            // A good batch afterwards is learned from as usual.
            assert!(learner.update_on_batch(&poisoned_batch(1.0)).unwrap());
            assert_eq!(learner.num_updates(), updates + 1);
        }
    }

    #[test]
    fn a_loss_above_the_limit_is_skipped_and_too_many_in_a_row_stop_the_learner() {
        let mut learner =
            tiny_learner(LearnerConfig { max_loss: 1e6, max_skipped_in_a_row: 3, ..Default::default() });
        let before = state(&learner);
        // Finite, but the critic loss is ~1e8 / B.
        let batch = poisoned_batch(1e4);
        assert!(!learner.update_on_batch(&batch).unwrap());
        assert!(!learner.update_on_batch(&batch).unwrap());
        assert_eq!(state(&learner), before);
        let err = learner.update_on_batch(&batch).unwrap_err();
        assert!(matches!(err, LearnerError::Diverged { count: 3, .. }), "{err}");
        assert!(err.to_string().contains("critic loss"), "{err}");
        assert_eq!(learner.skipped_updates(), 3);
    }

    /// `n` random pairs in one episode, actions inside the default box [-1, 1].
    fn tiny_demos(n: usize) -> cemd_proto::demos::Demonstrations {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let obs = (0..n * OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
        let actions = (0..n * ACT).map(|_| rng.random_range(-0.9..0.9)).collect();
        cemd_proto::demos::Demonstrations::new(OBS, ACT, obs, actions, vec![n], None).unwrap()
    }

    #[test]
    fn bc_drives_its_regression_loss_to_near_zero_on_a_tiny_set() {
        use crate::methods::expert::Selection;
        let cfg = LearnerConfig {
            variant: crate::Variant::Bc,
            actor_hidden: vec![32, 32],
            critic_hidden: vec![8],
            bc: bc::BcConfig { batch_size: 8, ..Default::default() },
            ..LearnerConfig::default()
        };
        let mut learner = Learner::new(&cfg, OBS, ACT).unwrap();
        let demos = tiny_demos(8);
        learner.set_expert_demos(&demos.observations, &demos.actions).unwrap();
        let empty = ReplayBuffer::new(1, OBS, ACT);
        let err = learner.update(&empty).unwrap_err();
        assert!(err.to_string().contains("expert"), "{err}");
        learner
            .set_expert_transitions(ExpertTransitions::build(&demos, &Selection::all(&demos), 1000).unwrap())
            .unwrap();
        // The BC error is the MSE of the policy on every pair, computed apart from the training loss.
        let before = learner.bc_error().unwrap().unwrap();
        let critic_before = to_host(&learner.critic.layers[0].weight).unwrap();
        for _ in 0..2000 {
            assert!(learner.update(&empty).unwrap());
        }
        let after = learner.bc_error().unwrap().unwrap();
        assert!(before > 0.1 && after < 1e-3, "BC error {before} -> {after}");
        assert_eq!(learner.num_updates(), 2000);
        assert_eq!(to_host(&learner.critic.layers[0].weight).unwrap(), critic_before, "no critic step");
        assert_eq!(learner.actor_opt.hyper.lr, 1e-3, "BC's own learning rate");
    }

    #[test]
    fn sqil_and_adril_learners_update_from_replay_and_the_expert_transitions() {
        use crate::methods::expert::Selection;
        for variant in [crate::Variant::Sqil, crate::Variant::Adril, crate::Variant::AdrilBalanced] {
            let cfg = LearnerConfig {
                batch_size: B,
                actor_hidden: vec![6],
                critic_hidden: vec![6],
                policy_delay: 1,
                variant,
                ..LearnerConfig::default()
            };
            let mut learner = Learner::new(&cfg, OBS, ACT).unwrap();
            let replay = crate::bench::random_replay(100, OBS, ACT, 1).unwrap();
            let err = learner.update(&replay).unwrap_err();
            assert!(matches!(err, LearnerError::Method(_)), "{variant:?}: {err}");
            let demos = tiny_demos(20);
            let expert = ExpertTransitions::build(&demos, &Selection::all(&demos), 1000).unwrap();
            learner.set_expert_transitions(expert).unwrap();
            for _ in 0..5 {
                assert!(learner.update(&replay).unwrap(), "{variant:?}");
            }
            assert!(all_finite(&state(&learner)), "{variant:?}");
            assert_eq!(learner.loss_weights().lambda_ub + learner.loss_weights().lambda_lb, 0.0);
        }
    }

    fn dac_learner() -> Learner {
        let cfg = LearnerConfig {
            batch_size: 3,
            actor_hidden: vec![6],
            critic_hidden: vec![6],
            policy_delay: 1,
            variant: crate::Variant::Dac,
            dac: crate::methods::dac::DacConfig { hidden: [8, 8], disc_batch: 4, ..Default::default() },
            ..LearnerConfig::default()
        };
        Learner::new(&cfg, OBS, ACT).unwrap()
    }

    #[test]
    fn dac_targets_bootstrap_the_absorbing_state_with_action_zero_and_its_actor_skips_absorbing_rows() {
        let mut learner = dac_learner();
        assert_eq!(learner.net_obs_dim, OBS + 1);
        let o = OBS + 1;
        let absorbing = [0.0, 0.0, 0.0, 1.0];
        // Rows: a plain transition, a termination (next state absorbing), the absorbing loop.
        let obs = [[0.3, -0.2, 0.5, 0.0], [0.1, 0.4, -0.6, 0.0], absorbing];
        let next = [[0.2, -0.1, 0.4, 0.0], absorbing, absorbing];
        let actions = [[0.5, -0.5], [0.25, 0.1], [0.0, 0.0]];
        let mut batch = Batch { size: 3, ..Batch::default() };
        for j in 0..3 {
            batch.obs.extend_from_slice(&obs[j]);
            batch.obs_action.extend_from_slice(&obs[j]);
            batch.obs_action.extend_from_slice(&actions[j]);
            batch.next_obs.extend_from_slice(&next[j]);
        }
        batch.reward = vec![1.0, 2.0, -3.0];
        batch.r_ub = batch.reward.clone();
        batch.not_done = vec![1.0; 3];
        batch.next_absorbing = vec![false, true, true];
        batch.absorbing = vec![false, false, true];
        let targets = learner.targets(&batch).unwrap();
        // By hand: y = r + gamma min(Q1', Q2')(s_abs, 0) for both rows whose next state is absorbing.
        let sa = [absorbing.as_slice(), &[0.0, 0.0]].concat();
        let q = to_host(
            learner
                .critic_target
                .forward(&Tensor::from_slice(&sa, (1, o + ACT), &Device::Cpu).unwrap())
                .unwrap()
                .output(),
        )
        .unwrap();
        let bootstrap = 0.99 * q[0].min(q[1]);
        for (j, r) in [(1, 2.0), (2, -3.0)] {
            assert!(
                (targets.y_g[j] - (r + bootstrap)).abs() < 1e-5,
                "row {j}: {} vs {}",
                targets.y_g[j],
                r + bootstrap
            );
        }
        // The plain row's next action is the target policy's (not zero).
        assert!(learner.scratch.next_obs_action[o..o + ACT].iter().any(|&a| a != 0.0));

        // The actor's loss is that of the two real rows alone.
        let (only_real, _) = actor_gradients(
            &learner.actor,
            &learner.critic,
            &batch.obs[..2 * o],
            (o, ACT),
            &learner.ones,
            &mut Scratch::default(),
        )
        .unwrap();
        assert_eq!(learner.actor_step(&batch).unwrap().unwrap(), only_real);
    }

    #[test]
    fn a_dac_policy_exports_without_the_indicator_and_its_learner_resumes_exactly() {
        use crate::methods::expert::Selection;
        let mut learner = dac_learner();
        let (net, _) = PolicyNet::from_safetensors(&learner.export_policy(1).unwrap()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for _ in 0..10 {
            let obs: Vec<f32> = (0..OBS).map(|_| rng.random_range(-2.0..2.0)).collect();
            let mut proto = [0.0; ACT];
            net.act(&obs, &mut proto).unwrap();
            let candle = learner.act(&obs).unwrap();
            for (c, p) in candle.iter().zip(&proto) {
                assert!((c - p).abs() < 1e-5, "{candle:?} vs {proto:?}");
            }
        }
        let demos = tiny_demos(30);
        learner
            .set_expert_transitions(ExpertTransitions::build(&demos, &Selection::all(&demos), 1000).unwrap())
            .unwrap();
        let replay = crate::bench::random_replay(200, OBS, ACT, 2).unwrap();
        for _ in 0..3 {
            assert!(learner.update(&replay).unwrap());
        }
        let dir = tempfile::tempdir().unwrap();
        learner.save_checkpoint(dir.path()).unwrap();
        let mut resumed = Learner::load_checkpoint(dir.path()).unwrap();
        resumed
            .set_expert_transitions(ExpertTransitions::build(&demos, &Selection::all(&demos), 1000).unwrap())
            .unwrap();
        for _ in 0..3 {
            learner.update(&replay).unwrap();
            resumed.update(&replay).unwrap();
        }
        assert_eq!(state(&learner), state(&resumed), "the resumed learner makes the same updates");
        let disc = |l: &Learner| -> Vec<Vec<f32>> {
            l.dac
                .as_ref()
                .unwrap()
                .disc
                .layers
                .iter()
                .flat_map(|(w, b)| [to_host(w).unwrap(), to_host(b).unwrap()])
                .collect()
        };
        assert_eq!(disc(&learner), disc(&resumed));
    }

    #[test]
    fn candle_actor_equals_proto_forward() {
        let cfg = LearnerConfig { action_bounds: ActionBounds::Symmetric(2.0), ..LearnerConfig::default() };
        let learner = Learner::new(&cfg, 15, 3).unwrap();
        let bytes = learner.export_policy(7).unwrap();
        let (net, version) = PolicyNet::from_safetensors(&bytes).unwrap();
        assert_eq!(version, 7);
        assert_eq!(
            (net.spec().action_scale.clone(), net.spec().action_center.clone()),
            (vec![2.0; 3], vec![0.0; 3])
        );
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

    /// `ctrlrange="0 2"` and `"-3 1"`: a box no single bound describes.
    fn offset_config() -> LearnerConfig {
        LearnerConfig {
            action_bounds: ActionBounds::PerDimension { low: vec![0.0, -3.0], high: vec![2.0, 1.0] },
            batch_size: 64,
            actor_hidden: vec![16],
            critic_hidden: vec![16],
            ..LearnerConfig::default()
        }
    }

    #[test]
    fn an_offset_box_is_spanned_by_the_actor_and_exported_with_it() {
        let learner = Learner::new(&offset_config(), 4, 2).unwrap();
        let (net, _) = PolicyNet::from_safetensors(&learner.export_policy(1).unwrap()).unwrap();
        assert_eq!(
            (net.spec().action_center.clone(), net.spec().action_scale.clone()),
            (vec![1.0, -1.0], vec![1.0, 2.0])
        );
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..50 {
            let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-20.0..20.0)).collect();
            let candle = learner.act(&obs).unwrap();
            let mut proto = [0.0; 2];
            net.act(&obs, &mut proto).unwrap();
            assert!((0.0..=2.0).contains(&candle[0]) && (-3.0..=1.0).contains(&candle[1]), "{candle:?}");
            for (c, p) in candle.iter().zip(&proto) {
                assert!((c - p).abs() < 1e-5, "candle {candle:?} vs proto {proto:?}");
            }
        }
    }

    #[test]
    fn target_smoothing_noise_scales_and_clamps_per_dimension() {
        // Noise far wider than the box: every smoothed target action is clamped, to its own
        // dimension's bounds.
        let cfg = LearnerConfig { policy_noise: 50.0, noise_clip: 50.0, ..offset_config() };
        let mut learner = Learner::new(&cfg, 4, 2).unwrap();
        assert_eq!(
            learner.target_noise,
            vec![(50.0, 50.0), (100.0, 100.0)],
            "std and clip times the half range"
        );
        let replay = crate::bench::random_replay(500, 4, 2, 1).unwrap();
        learner.update(&replay).unwrap();
        let actions: Vec<&[f32]> =
            learner.scratch.next_obs_action.chunks_exact(6).map(|row| &row[4..]).collect();
        assert_eq!(actions.len(), 2 * 64, "the next and the n-step bootstrap observations (cemd4)");
        for (d, (low, high)) in [(0.0, 2.0), (-3.0, 1.0)].into_iter().enumerate() {
            assert!(actions.iter().all(|a| (low..=high).contains(&a[d])), "dimension {d}: {actions:?}");
            assert!(
                actions.iter().any(|a| a[d] == low) && actions.iter().any(|a| a[d] == high),
                "dimension {d}"
            );
        }
    }

    #[test]
    fn a_symmetric_box_computes_max_action_times_tanh_exactly() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let m = 0.4f32;
        let head = Activation::tanh_onto(&ActionBox::symmetric(m, ACT).unwrap());
        let bounded = MlpGroup::new(&mut rng, 1, &[OBS, 6, ACT], head).unwrap();
        let linear = MlpGroup { output: Activation::Identity, ..bounded.clone() };
        let x: Vec<f32> = (0..B * OBS).map(|_| rng.random_range(-3.0..3.0)).collect();
        let x = Tensor::from_slice(&x, (B, OBS), &Device::Cpu).unwrap();
        let cache = bounded.forward(&x).unwrap();
        let y = to_host(cache.output()).unwrap();
        let z = to_host(linear.forward(&x).unwrap().output()).unwrap();
        let td3: Vec<f32> = z.iter().map(|z| z.tanh() * m).collect();
        assert_eq!(y, td3);
        // The backward pass through the head: TD3's `m - y^2 / m`, exactly.
        let d_out: Vec<f32> = (0..B * ACT).map(|i| i as f32 * 0.25 - 1.0).collect();
        let d = Tensor::from_slice(&d_out, (1, B, ACT), &Device::Cpu).unwrap();
        d.inplace_op2(cache.output(), &crate::kernels::ActGrad(&bounded.output)).unwrap();
        let expected: Vec<f32> = d_out.iter().zip(&y).map(|(d, y)| d * (m - y * y / m)).collect();
        assert_eq!(to_host(&d).unwrap(), expected);
    }
}
