//! Per-window training metrics: averages over the updates since the last report.

use serde::Serialize;

use crate::config::LossWeights;
use crate::loss::CriticTerms;

/// Window averages of one reporting period. Loss terms are summed over the twin critics (as optimised);
/// terms whose weight is zero are `None`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UpdateMetrics {
    /// Critic updates made in total, at the end of the window.
    pub num_updates: u64,
    /// Critic updates in this window.
    pub window_updates: u64,
    /// Actor updates in this window.
    pub window_actor_updates: u64,
    /// The minimised critic loss `L_g + lambda_ub L_gUB + lambda_lb L_LB`.
    pub critic_loss: Option<f32>,
    pub loss_g: Option<f32>,
    pub loss_ub: Option<f32>,
    pub loss_lb: Option<f32>,
    /// `-mean Q1(s, pi(s))`.
    pub actor_loss: Option<f32>,
    /// Mean of both critics' Q on the sampled batches.
    pub mean_q: Option<f32>,
    /// Mean `relu(y_LB - Q)`: how far Q sits below its n-step lower bound.
    pub lb_gap: Option<f32>,
    /// MSE between `policy(s_expert)` and `a_expert`, at the end of the window (when demos are set).
    pub bc_error: Option<f32>,
    /// SAC: the policy's entropy `-mean log pi` over the window's actor steps.
    pub entropy: Option<f32>,
    /// SAC: the temperature `alpha` at the end of the window.
    pub temperature: Option<f32>,
}

/// Running sums of the current window.
#[derive(Debug, Clone, Default)]
pub(crate) struct MetricsWindow {
    critic_updates: u64,
    actor_updates: u64,
    total: f64,
    l_g: f64,
    l_ub: f64,
    l_lb: f64,
    mean_q: f64,
    lb_gap: f64,
    actor_loss: f64,
    entropy: f64,
    entropy_steps: u64,
    temperature: Option<f32>,
}

impl MetricsWindow {
    pub fn add_critic(&mut self, t: &CriticTerms) {
        self.critic_updates += 1;
        self.total += t.total as f64;
        self.l_g += t.l_g as f64;
        self.l_ub += t.l_ub as f64;
        self.l_lb += t.l_lb as f64;
        self.mean_q += t.mean_q as f64;
        self.lb_gap += t.lb_gap as f64;
    }

    pub fn add_actor(&mut self, loss: f32) {
        self.actor_updates += 1;
        self.actor_loss += loss as f64;
    }

    /// SAC: one actor step's entropy and the temperature after its step.
    pub fn add_entropy(&mut self, entropy: f32, temperature: f32) {
        self.entropy += entropy as f64;
        self.entropy_steps += 1;
        self.temperature = Some(temperature);
    }

    /// The window's averages; the window starts afresh.
    pub fn take(&mut self, num_updates: u64, bc_error: Option<f32>, w: &LossWeights) -> UpdateMetrics {
        let n = self.critic_updates;
        let avg = |sum: f64, count: u64| (count > 0).then(|| (sum / count as f64) as f32);
        let m = UpdateMetrics {
            num_updates,
            window_updates: n,
            window_actor_updates: self.actor_updates,
            critic_loss: avg(self.total, n),
            loss_g: avg(self.l_g, n),
            loss_ub: avg(self.l_ub, n).filter(|_| w.lambda_ub > 0.0),
            loss_lb: avg(self.l_lb, n).filter(|_| w.lambda_lb > 0.0),
            actor_loss: avg(self.actor_loss, self.actor_updates),
            mean_q: avg(self.mean_q, n),
            lb_gap: avg(self.lb_gap, n).filter(|_| w.lambda_lb > 0.0),
            bc_error,
            entropy: avg(self.entropy, self.entropy_steps),
            temperature: self.temperature,
        };
        *self = Self::default();
        m
    }
}
