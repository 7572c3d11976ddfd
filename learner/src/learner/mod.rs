//! The learner: TD3 (sfujim's design) or SAC ([`crate::sac`]) with the CEMD critic loss, over
//! hand-written candle passes.
//!
//! One [`Learner::update`] is one critic step on a minibatch drawn by the config's method
//! ([`crate::methods`]: uniform replay for CEMD); with TD3 every `policy_delay`-th update also makes
//! the actor step and the Polyak target updates, with SAC every update makes the actor and
//! temperature steps and moves the target critics. BC's update is one regression step of the actor
//! instead.
//!
//! The rooms: [`targets`] (the TD targets `y_g`, `y_UB`, `y_LB`), [`critic`] (the critic step on
//! the CEMD loss), [`actor`] (the deterministic policy gradient, SAC's actor step and BC's
//! regression), [`optim`] (Adam, Polyak, gradient clipping), [`policy`] (acting and the exported
//! policy); this file holds the learner's state and the update's order.

use candle_core::{Device, Tensor};
use cemd_proto::action_bounds::ActionBox;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::{Algo, ConfigError, LearnerConfig, LossWeights};
use crate::guard::{Blowup, StepGuard};
use crate::kernels::{to_host, Activation};
use crate::methods::dac::Dac;
use crate::methods::expert::ExpertTransitions;
use crate::methods::{Method, Objective};
use crate::metrics::{MetricsWindow, UpdateMetrics};
use crate::mlp::{ones_row, MlpGroup};
use crate::replay::{Batch, ReplayBuffer};
use crate::sac::Temperature;
use crate::LearnerError;

mod actor;
mod critic;
mod optim;
mod policy;
mod targets;
#[cfg(test)]
pub(crate) mod tests;

use optim::polyak;
pub(crate) use optim::Adam;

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
}
