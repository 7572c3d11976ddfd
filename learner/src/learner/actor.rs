//! The actor's steps: TD3's deterministic policy gradient through critic 1, SAC's reparameterised
//! step ([`crate::sac`]) with its temperature, and BC's regression on expert pairs.

use candle_core::{Device, Tensor};

use super::optim::clip_global_norm;
use super::{Learner, Scratch};
use crate::guard::Blowup;
use crate::kernels::to_host;
use crate::methods::bc;
use crate::mlp::{Grads, MlpGroup};
use crate::replay::Batch;
use crate::sac;
use crate::LearnerError;

impl Learner {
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
    /// The actor step, unless the guard refuses its loss or gradient (then nothing changes).
    pub(super) fn actor_step(&mut self, batch: &Batch) -> Result<Result<f32, Blowup>, LearnerError> {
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
