//! Acting and the exported policy: deterministic actions (TD3's output, SAC's squashed mean), the
//! networks' input rows, and the actor as a proto [`PolicyNet`].

use candle_core::{Device, Tensor};
use cemd_proto::policy::{PolicyKind, PolicyNet, PolicySpec};

use super::Learner;
use crate::config::Algo;
use crate::kernels::to_host;
use crate::sac;
use crate::LearnerError;

impl Learner {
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
    pub(super) fn deterministic(&self, out: Vec<f32>) -> Vec<f32> {
        match self.cfg.algo {
            Algo::Td3 => out,
            Algo::Sac => sac::mean_actions(&self.bounds, &out),
        }
    }

    /// Observation rows as the networks see them: DAC's indicator (0: a real state) appended.
    pub(super) fn net_input(&self, obs: &[f32]) -> Vec<f32> {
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
