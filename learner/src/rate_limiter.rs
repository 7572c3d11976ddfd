//! A samples-per-insert rate limiter (Reverb's `SampleToInsertRatio`), so that learning curves
//! measured in env steps do not depend on how many actors feed the learner or how fast they run.
//!
//! After `min_inserts` warm-up transitions, the learner may make `updates_per_insert` updates per
//! inserted transition; when it is ahead it waits for data, and when the actors are ahead by more than
//! `slack_inserts` they are told (through [`cemd_proto::messages::Pace`]) to pause.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RateLimiterConfig {
    /// Transitions inserted before the first update (TD3's start steps, collected with random actions).
    pub min_inserts: u64,
    /// Updates per inserted transition (TD3: 1 update per env step).
    pub updates_per_insert: f64,
    /// How many transitions actors may run ahead of the learner before they pause.
    pub slack_inserts: u64,
}

impl Default for RateLimiterConfig {
    fn default() -> Self {
        RateLimiterConfig { min_inserts: 1000, updates_per_insert: 1.0, slack_inserts: 500 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimiter {
    config: RateLimiterConfig,
}

impl RateLimiter {
    pub fn new(config: RateLimiterConfig) -> Result<Self, String> {
        if !(config.updates_per_insert > 0.0 && config.updates_per_insert.is_finite()) {
            return Err(format!("updates_per_insert must be > 0, got {}", config.updates_per_insert));
        }
        Ok(RateLimiter { config })
    }

    /// Updates the learner is entitled to after `inserts` transitions.
    pub fn updates_allowed(&self, inserts: u64) -> u64 {
        if inserts < self.config.min_inserts {
            return 0;
        }
        ((inserts - self.config.min_inserts + 1) as f64 * self.config.updates_per_insert).floor() as u64
    }

    pub fn can_update(&self, inserts: u64, updates: u64) -> bool {
        updates < self.updates_allowed(inserts)
    }

    /// Transitions the actors may have delivered after `updates` updates before they pause.
    pub fn inserts_allowed(&self, updates: u64) -> u64 {
        let caught_up = (updates as f64 / self.config.updates_per_insert).ceil() as u64;
        self.config.min_inserts + caught_up + self.config.slack_inserts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_updates_during_warm_up_then_the_ratio_holds() {
        let r = RateLimiter::new(RateLimiterConfig {
            min_inserts: 10,
            updates_per_insert: 0.5,
            slack_inserts: 4,
        })
        .unwrap();
        assert_eq!(r.updates_allowed(9), 0);
        assert!(!r.can_update(9, 0));
        assert_eq!(r.updates_allowed(10), 0);
        assert_eq!(r.updates_allowed(11), 1);
        assert_eq!(r.updates_allowed(30), 10);
        assert!(r.can_update(30, 9));
        assert!(!r.can_update(30, 10));
        assert_eq!(r.inserts_allowed(0), 14);
        assert_eq!(r.inserts_allowed(10), 34);
        assert!(
            RateLimiter::new(RateLimiterConfig { updates_per_insert: 0.0, ..Default::default() }).is_err()
        );
    }

    #[test]
    fn actors_pause_before_the_learner_falls_behind_by_more_than_the_slack() {
        let r = RateLimiter::new(RateLimiterConfig::default()).unwrap();
        // Simulate: the learner always makes every update it may; inserts stop at the allowance.
        let (mut inserts, mut updates) = (0u64, 0u64);
        for _ in 0..10_000 {
            if inserts < r.inserts_allowed(updates) {
                inserts += 1;
            }
            if r.can_update(inserts, updates) {
                updates += 1;
            }
            assert!(inserts <= r.inserts_allowed(updates));
        }
        assert!(updates > 8000, "{updates}");
    }
}
