//! The critic step: the CEMD loss `L_g + lambda_ub L_gUB + lambda_lb L_LB` ([`crate::loss`]) on the
//! targets, or the method's own critic loss (IQ-Learn's), through the guard into Adam.

use candle_core::{Device, Tensor};

use super::Learner;
use crate::config::LossWeights;
use crate::guard::Blowup;
use crate::kernels::to_host;
use crate::loss::{critic_loss, CriticTerms, Targets};
use crate::methods::{iq_learn, Method};
use crate::mlp::{Grads, MlpGroup};
use crate::replay::Batch;
use crate::sac::Temperature;
use crate::LearnerError;

impl Learner {
    /// The critic step, unless the guard refuses its loss or gradient (then nothing changes).
    pub(super) fn critic_step(&mut self, batch: &Batch) -> Result<Result<CriticTerms, Blowup>, LearnerError> {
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
