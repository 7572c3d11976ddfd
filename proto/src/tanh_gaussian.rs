//! The tanh-Gaussian action head of a SAC policy, shared by the learner (which trains through it)
//! and the actors (which sample from it).
//!
//! The network's last layer gives, per action dimension, a mean `mu` and a raw log std `r`:
//! `log_std = log_std_min + (log_std_max - log_std_min) (tanh(r) + 1) / 2`, `u = mu + exp(log_std) eps`
//! with `eps ~ N(0, 1)`, and the action `center + scale tanh(u)`. Its log density is the Gaussian's
//! at `u` minus `ln(scale (1 - tanh(u)^2) + 1e-6)` (the change of variables onto the box, with
//! CleanRL's 1e-6 that keeps it finite at the box's edge).

use serde::{Deserialize, Serialize};

/// `ln(2 pi) / 2`.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// The head's constants: the range its log std is mapped onto.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TanhGaussian {
    pub log_std_min: f32,
    pub log_std_max: f32,
}

/// One dimension of one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SquashedDim {
    /// `center + scale tanh(u)`.
    pub action: f32,
    /// `tanh(u)`.
    pub y: f32,
    /// `exp(log_std)`.
    pub std: f32,
    /// This dimension's term of `log pi(action)`.
    pub log_prob: f32,
}

impl TanhGaussian {
    /// Refuses a range that is empty or not finite.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.log_std_min.is_finite()
            && self.log_std_max.is_finite()
            && self.log_std_min < self.log_std_max)
        {
            return Err(format!(
                "log_std_min {} must be below log_std_max {}, both finite",
                self.log_std_min, self.log_std_max
            ));
        }
        Ok(())
    }

    /// The log std a raw output `r` maps to.
    pub fn log_std(&self, raw: f32) -> f32 {
        self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (raw.tanh() + 1.0)
    }

    /// The sample for mean `mu`, raw log std `raw` and standard-normal noise `eps`, onto a box
    /// dimension of half range `scale` around `center`.
    pub fn squash(&self, mu: f32, raw: f32, eps: f32, scale: f32, center: f32) -> SquashedDim {
        let log_std = self.log_std(raw);
        let std = log_std.exp();
        let y = (mu + std * eps).tanh();
        // The Gaussian's log density at u = mu + std eps is -eps^2/2 - log_std - ln(2 pi)/2.
        let log_prob = -0.5 * eps * eps - log_std - HALF_LN_2PI - (scale * (1.0 - y * y) + 1e-6).ln();
        SquashedDim { action: center + scale * y, y, std, log_prob }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The log density is a density on the box: integrated over the action (by the midpoint rule,
    /// each action mapped back to its noise by `atanh`), it sums to 1, whatever the mean, std and box.
    #[test]
    fn the_log_density_integrates_to_one_over_the_box() {
        let head = TanhGaussian { log_std_min: -5.0, log_std_max: 2.0 };
        for (mu, raw, scale, center) in
            [(0.3f32, -0.2f32, 2.0f32, 1.0f32), (-1.1, 0.4, 0.5, -3.0), (0.0, -0.9, 1.0, 0.0)]
        {
            let std = head.log_std(raw).exp() as f64;
            let n = 200_000;
            let da = 2.0 * scale as f64 / n as f64;
            let mut total = 0.0f64;
            for k in 0..n {
                let action = center as f64 - scale as f64 + (k as f64 + 0.5) * da;
                let u = ((action - center as f64) / scale as f64).atanh();
                let eps = ((u - mu as f64) / std) as f32;
                let d = head.squash(mu, raw, eps, scale, center);
                assert!(
                    (d.action as f64 - action).abs() < 1e-4 * scale as f64,
                    "{} against {action}",
                    d.action
                );
                total += (d.log_prob as f64).exp() * da;
            }
            assert!(
                (total - 1.0).abs() < 2e-3,
                "mu {mu}, std {std}, box {center} +- {scale}: integral {total}"
            );
        }
    }

    #[test]
    fn the_log_std_spans_its_range_smoothly() {
        let head = TanhGaussian { log_std_min: -5.0, log_std_max: 2.0 };
        assert!((head.log_std(0.0) - (-1.5)).abs() < 1e-6);
        assert!(head.log_std(-20.0) >= -5.0 && head.log_std(-20.0) < -4.999);
        assert!(head.log_std(20.0) <= 2.0 && head.log_std(20.0) > 1.999);
        assert!(TanhGaussian { log_std_min: 2.0, log_std_max: 2.0 }.validate().is_err());
    }
}
