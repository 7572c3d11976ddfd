//! The optimiser's pieces: Adam over a network group, the Polyak target update, global-norm clipping.

use crate::config::LearnerConfig;
use crate::kernels::{AdamHyper, AdamStep, Polyak};
use crate::mlp::{Grads, MlpGroup};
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
    pub(super) fn new(net: &MlpGroup, lr: f32, cfg: &LearnerConfig) -> Self {
        let sizes: Vec<usize> = net.named_params().iter().map(|(_, t)| t.elem_count()).collect();
        Self {
            hyper: AdamHyper { lr, beta1: cfg.adam_beta1, beta2: cfg.adam_beta2, eps: cfg.adam_eps },
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// One step: every parameter tensor of `net` is updated in place.
    pub(super) fn apply(&mut self, net: &MlpGroup, grads: &Grads) -> candle_core::Result<()> {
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

/// `target <- tau * online + (1 - tau) * target`, parameter by parameter.
pub(super) fn polyak(target: &MlpGroup, online: &MlpGroup, tau: f32) -> candle_core::Result<()> {
    for ((_, t), (_, o)) in target.named_params().iter().zip(online.named_params()) {
        t.inplace_op2(o, &Polyak(tau))?;
    }
    Ok(())
}

/// Scales `grads` down so their global L2 norm is at most `max_norm`.
pub(super) fn clip_global_norm(grads: &mut Grads, max_norm: f32) -> Result<(), LearnerError> {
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
