//! The CEMD critic loss (paper eq. 9-11) on the twin critics, and its gradient w.r.t. their outputs:
//!
//! `L = sum_c [ MSE(Q_c, y_g) + lambda_ub MSE(Q_c, y_UB) + lambda_lb mean(relu(y_LB - Q_c)^2) ]`,
//! summed over the two critics `c` as TD3 sums its two MSE terms. Targets are constants (no gradient).

use crate::config::LossWeights;

/// The lower-bound shortfall `relu(y_LB - Q)`: how far `Q` sits *below* its n-step lower bound.
///
/// The sign lives here only. The paper's eq. 10 prints `(Q - Q_LB)_+`, but its text describes a lower
/// bound that adds a positive bias against under-estimation, and Tang (2020)'s lower-bound
/// Q-learning penalises only `Q` below the bound; REFERENCE.md follows Tang, and so do we. A `Q` above
/// its bound is consistent with the bound and costs nothing.
pub fn lb_shortfall(y_lb: f32, q: f32) -> f32 {
    (y_lb - q).max(0.0)
}

/// The TD targets of one minibatch (`y_ub`, `y_lb` only when their weight is non-zero).
#[derive(Debug, Clone, Default)]
pub struct Targets {
    pub y_g: Vec<f32>,
    pub y_ub: Option<Vec<f32>>,
    pub y_lb: Option<Vec<f32>>,
}

/// The loss terms of one critic update, each summed over the two critics.
#[derive(Debug, Clone, Copy, Default)]
pub struct CriticTerms {
    pub l_g: f32,
    pub l_ub: f32,
    pub l_lb: f32,
    /// The weighted total that is minimised.
    pub total: f32,
    /// Mean of both critics' Q over the batch.
    pub mean_q: f32,
    /// Mean of `relu(y_LB - Q)` over both critics and the batch.
    pub lb_gap: f32,
}

/// Computes the loss and writes `dL/dQ` into `grad` (same layout as `q`: critic-major, `[2, B]`).
pub fn critic_loss(q: &[f32], targets: &Targets, weights: &LossWeights, grad: &mut Vec<f32>) -> CriticTerms {
    let b = targets.y_g.len();
    let critics = q.len() / b.max(1);
    let inv_b = 1.0 / b as f32;
    grad.clear();
    grad.resize(q.len(), 0.0);
    let mut terms = CriticTerms::default();
    for c in 0..critics {
        for j in 0..b {
            let i = c * b + j;
            let qi = q[i];
            let e_g = qi - targets.y_g[j];
            terms.l_g += e_g * e_g * inv_b;
            let mut dq = e_g;
            if let Some(y_ub) = &targets.y_ub {
                let e_ub = qi - y_ub[j];
                terms.l_ub += e_ub * e_ub * inv_b;
                dq += weights.lambda_ub * e_ub;
            }
            if let Some(y_lb) = &targets.y_lb {
                let short = lb_shortfall(y_lb[j], qi);
                terms.l_lb += short * short * inv_b;
                terms.lb_gap += short;
                // d/dQ relu(y - Q)^2 = -2 relu(y - Q).
                dq -= weights.lambda_lb * short;
            }
            grad[i] = 2.0 * inv_b * dq;
            terms.mean_q += qi;
        }
    }
    let n = q.len().max(1) as f32;
    terms.mean_q /= n;
    terms.lb_gap /= n;
    terms.total = terms.l_g + weights.lambda_ub * terms.l_ub + weights.lambda_lb * terms.l_lb;
    terms
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights() -> LossWeights {
        LossWeights { lambda_ub: 0.15, lambda_lb: 0.15, n_step: 6 }
    }

    fn targets(y_lb: Vec<f32>) -> Targets {
        Targets { y_g: vec![0.5, -1.0, 2.0], y_ub: Some(vec![1.0, 0.0, 2.5]), y_lb: Some(y_lb) }
    }

    #[test]
    fn lower_bound_is_zero_above_and_positive_below() {
        let q = [1.0, 0.0, 3.0, 1.2, 0.1, 2.9];
        let mut g = Vec::new();
        // Every Q above its bound: no lower-bound loss, no gradient from it.
        let above = critic_loss(&q, &targets(vec![0.0, -0.5, 2.0]), &weights(), &mut g);
        assert_eq!(above.l_lb, 0.0);
        assert_eq!(above.lb_gap, 0.0);
        // One Q below its bound (critic 0, row 1: Q 0.0 < 0.05): positive.
        let below = critic_loss(&q, &targets(vec![0.0, 0.05, 2.0]), &weights(), &mut g);
        assert!(below.l_lb > 0.0);
        assert!((below.l_lb - 0.05f32 * 0.05 / 3.0).abs() < 1e-7);
    }

    #[test]
    fn gradient_matches_finite_differences_for_each_term() {
        let q = [1.0, 0.0, 3.0, 1.2, 0.1, 2.9];
        let t = targets(vec![1.5, 0.4, 2.0]);
        for w in [
            LossWeights { lambda_ub: 0.0, lambda_lb: 0.0, n_step: 1 },
            LossWeights { lambda_ub: 1.0, lambda_lb: 0.0, n_step: 1 },
            LossWeights { lambda_ub: 0.0, lambda_lb: 1.0, n_step: 6 },
            weights(),
        ] {
            let mut g = Vec::new();
            critic_loss(&q, &t, &w, &mut g);
            for i in 0..q.len() {
                let eps = 1e-3;
                let mut qp = q;
                let mut qm = q;
                qp[i] += eps;
                qm[i] -= eps;
                let mut scratch = Vec::new();
                let fd = (critic_loss(&qp, &t, &w, &mut scratch).total
                    - critic_loss(&qm, &t, &w, &mut scratch).total)
                    / (2.0 * eps);
                assert!((fd - g[i]).abs() < 1e-3, "weights {w:?} index {i}: fd {fd} vs {}", g[i]);
            }
        }
    }
}
