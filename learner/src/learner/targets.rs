//! The TD targets of the CEMD critic loss: `y_g` (one-step, or n-step with `td_n_step`), the upper
//! bound's `y_UB` on `r_UB` and the lower bound's n-step `y_LB`.

use candle_core::{Device, Tensor};
use rand_distr::{Distribution, StandardNormal};

use super::Learner;
use crate::kernels::to_host;
use crate::loss::Targets;
use crate::replay::Batch;
use crate::sac::{self, Temperature};
use crate::LearnerError;

impl Learner {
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
}
