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
    /// Transitions inserted before the first update (TD3's start steps, collected with random
    /// actions). Unset (the default): the task's preset ([`crate::start_steps`]: 25k for the
    /// locomotion robots, 1000 for the fast tasks); a value set here always wins.
    pub min_inserts: Option<u64>,
    /// Updates per inserted transition (TD3: 1 update per env step).
    pub updates_per_insert: f64,
    /// How many transitions actors may run ahead of the learner before they pause.
    pub slack_inserts: u64,
}

impl Default for RateLimiterConfig {
    fn default() -> Self {
        RateLimiterConfig { min_inserts: None, updates_per_insert: 1.0, slack_inserts: 500 }
    }
}

impl RateLimiterConfig {
    /// This config with `task`'s start steps where it leaves `min_inserts` unset.
    pub fn for_task(&self, task: &str) -> Self {
        Self {
            min_inserts: Some(self.min_inserts.unwrap_or_else(|| crate::start_steps::start_steps(task))),
            ..*self
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimiter {
    config: RateLimiterConfig,
    min_inserts: u64,
}

impl RateLimiter {
    /// Refuses a config whose start steps are not resolved for the task ([`RateLimiterConfig::for_task`]).
    pub fn new(config: RateLimiterConfig) -> Result<Self, String> {
        if !(config.updates_per_insert > 0.0 && config.updates_per_insert.is_finite()) {
            return Err(format!("updates_per_insert must be > 0, got {}", config.updates_per_insert));
        }
        let min_inserts = config
            .min_inserts
            .ok_or("rate.min_inserts (the start steps) is unset: resolve it for the task first")?;
        Ok(RateLimiter { config, min_inserts })
    }

    /// Updates the learner is entitled to after `inserts` transitions.
    pub fn updates_allowed(&self, inserts: u64) -> u64 {
        if inserts < self.min_inserts {
            return 0;
        }
        ((inserts - self.min_inserts + 1) as f64 * self.config.updates_per_insert).floor() as u64
    }

    pub fn can_update(&self, inserts: u64, updates: u64) -> bool {
        updates < self.updates_allowed(inserts)
    }

    /// Transitions the actors may have delivered after `updates` updates before they pause.
    pub fn inserts_allowed(&self, updates: u64) -> u64 {
        let caught_up = (updates as f64 / self.config.updates_per_insert).ceil() as u64;
        self.min_inserts + caught_up + self.config.slack_inserts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_updates_during_warm_up_then_the_ratio_holds() {
        let r = RateLimiter::new(RateLimiterConfig {
            min_inserts: Some(10),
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
        let resolved = RateLimiterConfig::default().for_task("hopper");
        assert!(RateLimiter::new(RateLimiterConfig { updates_per_insert: 0.0, ..resolved }).is_err());
    }

    #[test]
    fn start_steps_are_the_tasks_unless_set() {
        let unset = RateLimiterConfig::default();
        assert_eq!(unset.for_task("hopper").min_inserts, Some(25_000));
        assert_eq!(unset.for_task("humanoid").min_inserts, Some(25_000));
        assert_eq!(unset.for_task("inverted-pendulum").min_inserts, Some(1_000));
        assert_eq!(unset.for_task("pendulum-swingup").min_inserts, Some(1_000));
        let explicit = RateLimiterConfig { min_inserts: Some(5_000), ..unset };
        assert_eq!(explicit.for_task("hopper").min_inserts, Some(5_000), "an explicit value wins");
        assert_eq!(explicit.for_task("pendulum-swingup").min_inserts, Some(5_000));
        let err = RateLimiter::new(unset).unwrap_err();
        assert!(err.contains("min_inserts"), "{err}");
        let written: RateLimiterConfig = toml::from_str("min_inserts = 25000\n").unwrap();
        assert_eq!(
            written.min_inserts,
            Some(25_000),
            "configs written before it was optional read as they did"
        );
    }

    #[test]
    fn actors_pause_before_the_learner_falls_behind_by_more_than_the_slack() {
        let r = RateLimiter::new(RateLimiterConfig::default().for_task("inverted-pendulum")).unwrap();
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
