//! The update guard: a step whose loss or gradient is not finite, or has exploded, never reaches the
//! weights. It is checked after the gradients are computed and before Adam applies them, so a
//! skipped step leaves both the parameters and the Adam moments exactly as they were.

use crate::mlp::Grads;

/// Why a step was skipped: which network, which quantity, its value and the limit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the {network} {quantity} is {value} (limit {limit})")]
pub struct Blowup {
    pub network: &'static str,
    pub quantity: &'static str,
    pub value: f32,
    pub limit: f32,
}

/// The limits of [`crate::LearnerConfig`]: `max_loss`, `max_grad_norm`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepGuard {
    pub max_loss: f32,
    pub max_grad_norm: f32,
}

impl StepGuard {
    /// Refuses a step of `network` whose `loss` (in magnitude) or gradient norm is not finite or
    /// above its limit.
    pub fn check(
        &self,
        network: &'static str,
        loss: f32,
        grads: &Grads,
    ) -> candle_core::Result<Result<(), Blowup>> {
        let over = |quantity, value: f32, limit: f32| {
            (value.is_nan() || value.abs() > limit).then_some(Blowup { network, quantity, value, limit })
        };
        if let Some(blowup) = over("loss", loss, self.max_loss) {
            return Ok(Err(blowup));
        }
        match over("gradient norm", grad_norm(grads)?, self.max_grad_norm) {
            Some(blowup) => Ok(Err(blowup)),
            None => Ok(Ok(())),
        }
    }
}

/// The Euclidean norm of all gradients together (infinite if their squares overflow f32).
pub fn grad_norm(grads: &Grads) -> candle_core::Result<f32> {
    let mut sum = 0.0f32;
    for (dw, db) in grads {
        sum += dw.sqr()?.sum_all()?.to_scalar::<f32>()? + db.sqr()?.sum_all()?.to_scalar::<f32>()?;
    }
    Ok(sum.sqrt())
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use super::*;

    fn grads(values: &[f32]) -> Grads {
        let dw = Tensor::from_slice(values, (1, values.len()), &Device::Cpu).unwrap();
        let db = Tensor::zeros(1, candle_core::DType::F32, &Device::Cpu).unwrap();
        vec![(dw, db)]
    }

    #[test]
    fn a_finite_step_within_the_limits_passes_and_others_are_named() {
        let guard = StepGuard { max_loss: 100.0, max_grad_norm: 10.0 };
        assert_eq!(guard.check("critic", 99.0, &grads(&[3.0, 4.0])).unwrap(), Ok(()));
        assert_eq!(
            guard.check("actor", -99.0, &grads(&[3.0, 4.0])).unwrap(),
            Ok(()),
            "a negative actor loss"
        );
        let err = guard.check("critic", f32::NAN, &grads(&[1.0])).unwrap().unwrap_err();
        assert_eq!((err.network, err.quantity), ("critic", "loss"));
        let err = guard.check("actor", -1e3, &grads(&[1.0])).unwrap().unwrap_err();
        assert_eq!((err.network, err.quantity, err.value), ("actor", "loss", -1e3));
        let err = guard.check("critic", 1.0, &grads(&[6.0, 8.0, 1.0])).unwrap().unwrap_err();
        assert_eq!(err.quantity, "gradient norm");
        assert!(err.to_string().contains("critic gradient norm"), "{err}");
        let err = guard.check("critic", 1.0, &grads(&[1e30])).unwrap().unwrap_err();
        assert_eq!(err.value, f32::INFINITY, "the squares overflow: not finite");
        assert_eq!(grad_norm(&grads(&[3.0, 4.0])).unwrap(), 5.0);
    }
}
