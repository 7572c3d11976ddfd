//! How big the per-step rewards are: mean and quantiles over a window, so a run whose EMD reward
//! has vanished (an agent far from every expert atom, e.g. beyond near-constant standardised
//! dimensions) is seen in the metrics instead of passing for imitation.

use serde::{Deserialize, Serialize};

/// Rewards seen since the last [`RewardScale::take`].
#[derive(Debug, Clone, Default)]
pub struct RewardScale {
    values: Vec<f32>,
}

/// Summary of one window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScaleSummary {
    pub n: usize,
    pub mean: f64,
    pub p10: f64,
    pub p50: f64,
    pub p90: f64,
    pub max: f64,
}

impl ScaleSummary {
    /// Whether nine in ten rewards are below `fraction` of the largest reward `alpha` can give.
    pub fn vanished(&self, alpha: f64, fraction: f64) -> bool {
        self.n > 0 && self.p90 < fraction * alpha
    }
}

impl RewardScale {
    pub fn push(&mut self, r: f32) {
        if r.is_finite() {
            self.values.push(r);
        }
    }

    pub fn extend(&mut self, rs: &[f32]) {
        for &r in rs {
            self.push(r);
        }
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The window's summary (nearest-rank quantiles), and a fresh window.
    pub fn take(&mut self) -> Option<ScaleSummary> {
        if self.values.is_empty() {
            return None;
        }
        let mut v = std::mem::take(&mut self.values);
        v.sort_by(|a, b| a.total_cmp(b));
        let n = v.len();
        let rank = |q: f64| v[((q * n as f64).ceil() as usize).clamp(1, n) - 1] as f64;
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
        Some(ScaleSummary { n, mean, p10: rank(0.1), p50: rank(0.5), p90: rank(0.9), max: v[n - 1] as f64 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_nearest_rank_and_the_window_resets() {
        let mut s = RewardScale::default();
        assert_eq!(s.take(), None);
        // 1..=10 shuffled, plus a NaN that is not counted.
        s.extend(&[7.0, 3.0, 10.0, 1.0, f32::NAN, 5.0, 9.0, 2.0, 8.0, 4.0, 6.0]);
        let m = s.take().unwrap();
        assert_eq!((m.n, m.p10, m.p50, m.p90, m.max), (10, 1.0, 5.0, 9.0, 10.0));
        assert!((m.mean - 5.5).abs() < 1e-12);
        assert!(s.is_empty());
        s.extend(&[1e-9; 50]);
        let tiny = s.take().unwrap();
        assert!(tiny.vanished(5.0, 1e-3) && !m.vanished(5.0, 1e-3));
    }
}
