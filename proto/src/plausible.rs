//! Plausibility: values a message can carry but no real cemd producer makes.
//!
//! Decoding ([`crate::wire`] and each message's `validate`) refuses what is no message at all:
//! wrong shapes, non-finite numbers, impossible counters. The rules here need to know the task and
//! the run (action bounds, horizon, the EMD reward scale, the policy versions seen so far), so the
//! component that knows them applies them right after decoding: the learner to the batches it would
//! put in replay, the reward server to the transitions it would reward, an actor to the policies it
//! would act with. A refused message is counted under [`Implausible::reason`] and dropped.

use serde::{Deserialize, Serialize};

use crate::messages::{PolicyWeights, TransitionBatch};

/// The thresholds of the rules; the task's own bounds come from its spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlausibilityConfig {
    /// Largest |value| accepted in an observation (default 1e4). The tasks' observations are
    /// positions, angles and velocities, not standardised, of order 10 at most; a simulation that
    /// diverges goes far beyond, and its steps are not worth learning from either.
    pub max_abs_observation: f32,
    /// Slack beyond the task's per-dimension action bounds, times `max(1, |bound|)` (default
    /// 1e-5). Actors clip their actions to the bounds, so a real action lies within them.
    pub action_tolerance: f32,
    /// Slack beyond `[0, alpha]` for the EMD rewards, and below `r_g` for `r_ub`, times
    /// `max(1, |alpha|)` (default 1e-5). The reward server's rewards are `alpha * exp(-sigma e)`
    /// with a cost `e >= 0`, and the upper-bound reward uses a cost `e_LB <= e`.
    pub reward_tolerance: f32,
    /// Most a policy version may step past the one an actor holds (default 100000). Versions count
    /// the learner's updates and advance by `broadcast_every` (100 by default) from one broadcast to
    /// the next; a forged version far ahead would make the actor refuse every real broadcast after it.
    pub max_version_jump: u64,
}

impl Default for PlausibilityConfig {
    fn default() -> Self {
        PlausibilityConfig {
            max_abs_observation: 1e4,
            action_tolerance: 1e-5,
            reward_tolerance: 1e-5,
            max_version_jump: 100_000,
        }
    }
}

impl PlausibilityConfig {
    /// Refuses thresholds that would refuse every message or none by accident.
    pub fn validate(&self) -> Result<(), String> {
        if self.max_abs_observation.is_nan() || self.max_abs_observation <= 0.0 {
            return Err(format!(
                "plausibility.max_abs_observation must be > 0, got {}",
                self.max_abs_observation
            ));
        }
        for (name, v) in
            [("action_tolerance", self.action_tolerance), ("reward_tolerance", self.reward_tolerance)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("plausibility.{name} must be finite and >= 0, got {v}"));
            }
        }
        if self.max_version_jump == 0 {
            return Err("plausibility.max_version_jump must be at least 1".into());
        }
        Ok(())
    }
}

/// What was implausible about a message: the field, the value and the bound it broke.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Implausible {
    #[error("{field}[{index}] = {value} lies outside [{low}, {high}]")]
    OutOfBounds { field: &'static str, index: usize, value: f32, low: f32, high: f32 },
    #[error("r_ub[{index}] = {r_ub} lies below r_g[{index}] = {r_g}")]
    UpperBelowGreedy { index: usize, r_g: f32, r_ub: f32 },
    #[error("steps {first_step}..{next_step} run past the task's horizon of {horizon} steps")]
    PastHorizon { first_step: u32, next_step: u64, horizon: u64 },
    #[error("the batch starts at step {found}, its episode stream is at step {expected}")]
    StepJump { expected: u64, found: u32 },
    #[error("a batch of an episode that has already ended")]
    AfterEpisodeEnd,
    #[error("policy version {found} jumps past the held version {held} by more than {max}")]
    VersionJump { held: u64, found: u64, max: u64 },
    #[error("policy version {found} is below the held version {held}, and the learner has not restarted")]
    VersionWentBack { held: u64, found: u64 },
    #[error("policy version {version} is ahead of the learner step {learner_step} it was taken at")]
    VersionAheadOfLearner { version: u64, learner_step: u64 },
    #[error("the policy bytes carry version {embedded}, the message version {version}")]
    VersionMismatch { version: u64, embedded: u64 },
}

impl Implausible {
    /// The rule that refused, as a counter name (`actions_out_of_bounds`, `step_jump`, ...).
    pub fn reason(&self) -> String {
        match self {
            Implausible::OutOfBounds { field, .. } => format!("{field}_out_of_bounds"),
            Implausible::UpperBelowGreedy { .. } => "r_ub_below_r_g".into(),
            Implausible::PastHorizon { .. } => "past_horizon".into(),
            Implausible::StepJump { .. } => "step_jump".into(),
            Implausible::AfterEpisodeEnd => "after_episode_end".into(),
            Implausible::VersionJump { .. } => "version_jump".into(),
            Implausible::VersionWentBack { .. } => "version_went_back".into(),
            Implausible::VersionAheadOfLearner { .. } => "version_ahead_of_learner".into(),
            Implausible::VersionMismatch { .. } => "version_mismatch".into(),
        }
    }
}

/// The rules one component applies to batches: the config's thresholds and what the component knows
/// of the task (the reward server, which has no task, checks observations only).
#[derive(Debug, Clone, PartialEq)]
pub struct Plausibility {
    config: PlausibilityConfig,
    /// Per-dimension `(low, high)` of the task's actions.
    action_bounds: Option<(Vec<f32>, Vec<f32>)>,
    /// Steps per episode of the task: no step index reaches it.
    horizon: Option<u64>,
    /// The EMD rewards' scale alpha.
    alpha: Option<f32>,
}

/// `[low, high]` widened by `tolerance` times the bound's magnitude (at least 1).
fn widened(low: f32, high: f32, tolerance: f32) -> (f32, f32) {
    (low - tolerance * low.abs().max(1.0), high + tolerance * high.abs().max(1.0))
}

/// The first value of `values` outside `[low, high]` (NaN included), as an error naming `field`.
fn check_range(field: &'static str, values: &[f32], low: f32, high: f32) -> Result<(), Implausible> {
    match values.iter().position(|v| !(*v >= low && *v <= high)) {
        Some(index) => Err(Implausible::OutOfBounds { field, index, value: values[index], low, high }),
        None => Ok(()),
    }
}

impl Plausibility {
    pub fn new(config: PlausibilityConfig) -> Self {
        Plausibility { config, action_bounds: None, horizon: None, alpha: None }
    }

    /// The task's per-dimension action bounds (`EnvSpec::action_low`, `action_high`).
    pub fn with_action_bounds(mut self, low: &[f32], high: &[f32]) -> Self {
        self.action_bounds = Some((low.to_vec(), high.to_vec()));
        self
    }

    /// The task's episode horizon.
    pub fn with_horizon(mut self, horizon: u64) -> Self {
        self.horizon = Some(horizon);
        self
    }

    /// The reward server's alpha, which every EMD reward lies below.
    pub fn with_reward_scale(mut self, alpha: f64) -> Self {
        self.alpha = Some(alpha as f32);
        self
    }

    pub fn config(&self) -> &PlausibilityConfig {
        &self.config
    }

    /// Actions within the task's bounds, observations within the configured bound, step indices
    /// within the horizon. A batch of another action width is the shape check's to refuse.
    pub fn check_transitions(&self, batch: &TransitionBatch) -> Result<(), Implausible> {
        if let Some(horizon) = self.horizon {
            if batch.next_step() > horizon {
                return Err(Implausible::PastHorizon {
                    first_step: batch.first_step,
                    next_step: batch.next_step(),
                    horizon,
                });
            }
        }
        if let Some((low, high)) = &self.action_bounds {
            let width = (batch.act_dim as usize).max(1);
            for (row, action) in batch.actions.chunks_exact(width).enumerate() {
                for (d, ((&a, &lo), &hi)) in action.iter().zip(low).zip(high).enumerate() {
                    let (lo, hi) = widened(lo, hi, self.config.action_tolerance);
                    if !(a >= lo && a <= hi) {
                        let index = row * width + d;
                        return Err(Implausible::OutOfBounds {
                            field: "actions",
                            index,
                            value: a,
                            low: lo,
                            high: hi,
                        });
                    }
                }
            }
        }
        let bound = self.config.max_abs_observation;
        check_range("observations", &batch.observations, -bound, bound)?;
        check_range("next_observations", &batch.next_observations, -bound, bound)
    }

    /// A rewarded batch's `r_g` and `r_ub` (checked besides its transitions): both EMD rewards within `[0, alpha]`, and `r_ub >= r_g` (nothing to check without an alpha).
    pub fn check_rewards(&self, r_g: &[f32], r_ub: &[f32]) -> Result<(), Implausible> {
        let Some(alpha) = self.alpha else { return Ok(()) };
        let slack = self.config.reward_tolerance * alpha.abs().max(1.0);
        let (low, high) = (alpha.min(0.0) - slack, alpha.max(0.0) + slack);
        check_range("r_g", r_g, low, high)?;
        check_range("r_ub", r_ub, low, high)?;
        match r_g.iter().zip(r_ub).position(|(g, ub)| *ub < *g - slack) {
            Some(index) => Err(Implausible::UpperBelowGreedy { index, r_g: r_g[index], r_ub: r_ub[index] }),
            None => Ok(()),
        }
    }
}

/// Whether `batch` continues its episode stream, which is at step `expected`: `None` for a stream
/// not seen yet, which may start at any step (a consumer that restarted joins its streams midway).
pub fn check_continues(expected: Option<u64>, batch: &TransitionBatch) -> Result<(), Implausible> {
    match expected {
        Some(expected) if batch.first_step as u64 != expected => {
            Err(Implausible::StepJump { expected, found: batch.first_step })
        }
        _ => Ok(()),
    }
}

/// Whether an actor holding version `held` may take `weights`, whose safetensors carry the version
/// `embedded`. `held` is `None` before the first policy and after the learner restarted (a resumed
/// learner goes on from its checkpoint's version, which may be older). An equal version is a
/// repeat (a broadcast that also answered a query), not an error.
pub fn check_policy_version(
    config: &PlausibilityConfig,
    held: Option<u64>,
    weights: &PolicyWeights,
    embedded: u64,
) -> Result<(), Implausible> {
    let version = weights.version;
    if embedded != version {
        return Err(Implausible::VersionMismatch { version, embedded });
    }
    // The learner's version is the update count of a broadcast made at or before `learner_step`.
    if version > weights.learner_step {
        return Err(Implausible::VersionAheadOfLearner { version, learner_step: weights.learner_step });
    }
    let Some(held) = held else { return Ok(()) };
    if version < held {
        return Err(Implausible::VersionWentBack { held, found: version });
    }
    if version - held > config.max_version_jump {
        return Err(Implausible::VersionJump { held, found: version, max: config.max_version_jump });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::StreamId;

    /// Two steps of a task with obs 2, act 2 and bounds [-1, 1] x [0, 2].
    fn batch() -> TransitionBatch {
        TransitionBatch {
            run: "r".into(),
            stream: StreamId { actor: 0, incarnation: 1, episode: 2 },
            first_step: 10,
            policy_version: 3,
            obs_dim: 2,
            act_dim: 2,
            observations: vec![0.5, -3.0, 9999.0, 1.0],
            actions: vec![-1.0, 0.0, 1.0, 2.0],
            next_observations: vec![9999.0, 1.0, -9999.0, 0.0],
            env_rewards: vec![1.0, 1.0],
            terminated: false,
            truncated: false,
        }
    }

    fn rules() -> Plausibility {
        Plausibility::new(PlausibilityConfig::default())
            .with_action_bounds(&[-1.0, 0.0], &[1.0, 2.0])
            .with_horizon(12)
            .with_reward_scale(5.0)
    }

    #[test]
    fn what_a_real_producer_sends_passes_including_values_on_the_bounds() {
        assert_eq!(rules().check_transitions(&batch()), Ok(()));
        assert_eq!(rules().check_rewards(&[0.0, 5.0], &[0.0, 5.0]), Ok(()));
        let mut b = batch();
        b.actions[3] = 2.0 + 1e-6;
        assert_eq!(rules().check_transitions(&b), Ok(()), "rounding within the tolerance");
    }

    #[test]
    fn an_action_outside_its_own_dimensions_bounds_is_refused() {
        let mut b = batch();
        // -0.5 is inside dimension 0's bounds but not inside dimension 1's [0, 2].
        b.actions[3] = -0.5;
        let err = rules().check_transitions(&b).unwrap_err();
        assert!(
            matches!(err, Implausible::OutOfBounds { field: "actions", index: 3, value, low, .. }
                if value == -0.5 && low < 0.0 && low > -1e-4),
            "{err:?}"
        );
        assert_eq!(err.reason(), "actions_out_of_bounds");
        b.actions[3] = 0.0;
        b.actions[0] = -1.001;
        assert!(matches!(rules().check_transitions(&b), Err(Implausible::OutOfBounds { index: 0, .. })));
    }

    #[test]
    fn observations_beyond_the_configured_bound_are_refused() {
        let mut b = batch();
        b.next_observations[2] = -10_001.0;
        let err = rules().check_transitions(&b).unwrap_err();
        assert_eq!(
            err,
            Implausible::OutOfBounds {
                field: "next_observations",
                index: 2,
                value: -10_001.0,
                low: -1e4,
                high: 1e4
            }
        );
        let mut b = batch();
        b.observations[1] = 2e4;
        assert_eq!(rules().check_transitions(&b).unwrap_err().reason(), "observations_out_of_bounds");
        let lenient =
            Plausibility::new(PlausibilityConfig { max_abs_observation: 1e5, ..Default::default() });
        assert_eq!(lenient.check_transitions(&b), Ok(()));
    }

    #[test]
    fn step_indices_past_the_horizon_are_refused() {
        let mut b = batch();
        b.first_step = 11;
        assert_eq!(
            rules().check_transitions(&b),
            Err(Implausible::PastHorizon { first_step: 11, next_step: 13, horizon: 12 })
        );
    }

    #[test]
    fn emd_rewards_outside_zero_to_alpha_or_an_upper_bound_below_greedy_are_refused() {
        let err = rules().check_rewards(&[0.5, 5.01], &[0.5, 5.0]).unwrap_err();
        assert!(matches!(err, Implausible::OutOfBounds { field: "r_g", index: 1, .. }), "{err:?}");
        let err = rules().check_rewards(&[0.5, 1.0], &[0.5, -0.1]).unwrap_err();
        assert_eq!(err.reason(), "r_ub_out_of_bounds");
        let err = rules().check_rewards(&[0.5, 1e30], &[0.5, 1e30]).unwrap_err();
        assert!(matches!(err, Implausible::OutOfBounds { field: "r_g", .. }));
        let err = rules().check_rewards(&[0.5, 2.0], &[0.5, 1.0]).unwrap_err();
        assert_eq!(err, Implausible::UpperBelowGreedy { index: 1, r_g: 2.0, r_ub: 1.0 });
        // Without an alpha (an expert's env reward), there is nothing to check.
        let no_alpha = Plausibility::new(PlausibilityConfig::default());
        assert_eq!(no_alpha.check_rewards(&[9.0, 9.0], &[1.0, 1.0]), Ok(()));
    }

    #[test]
    fn a_batch_must_continue_its_stream_exactly() {
        let b = batch();
        assert_eq!(check_continues(None, &b), Ok(()), "a stream seen first midway (after a restart)");
        assert_eq!(check_continues(Some(10), &b), Ok(()));
        assert_eq!(check_continues(Some(4), &b), Err(Implausible::StepJump { expected: 4, found: 10 }));
        assert_eq!(check_continues(Some(12), &b).unwrap_err().reason(), "step_jump");
    }

    #[test]
    fn policy_versions_that_jump_go_back_or_disagree_are_refused() {
        let config = PlausibilityConfig { max_version_jump: 1000, ..Default::default() };
        let w = |version, learner_step| PolicyWeights {
            run: "r".into(),
            version,
            learner_step,
            safetensors: vec![1],
        };
        assert_eq!(
            check_policy_version(&config, None, &w(900_000, 900_000), 900_000),
            Ok(()),
            "a first policy"
        );
        assert_eq!(check_policy_version(&config, Some(500), &w(600, 650), 600), Ok(()));
        assert_eq!(check_policy_version(&config, Some(500), &w(500, 500), 500), Ok(()), "a repeat");
        assert_eq!(
            check_policy_version(&config, Some(500), &w(1500, 1500), 1500),
            Ok(()),
            "the largest jump"
        );
        assert_eq!(
            check_policy_version(&config, Some(500), &w(1501, 1501), 1501),
            Err(Implausible::VersionJump { held: 500, found: 1501, max: 1000 })
        );
        assert_eq!(
            check_policy_version(&config, Some(500), &w(400, 400), 400),
            Err(Implausible::VersionWentBack { held: 500, found: 400 })
        );
        assert_eq!(
            check_policy_version(&config, None, &w(u64::MAX, 10), u64::MAX),
            Err(Implausible::VersionAheadOfLearner { version: u64::MAX, learner_step: 10 })
        );
        assert_eq!(
            check_policy_version(&config, Some(500), &w(600, 600), 7),
            Err(Implausible::VersionMismatch { version: 600, embedded: 7 })
        );
    }

    #[test]
    fn thresholds_that_cannot_work_are_refused_by_name() {
        assert_eq!(PlausibilityConfig::default().validate(), Ok(()));
        for (bad, name) in [
            (PlausibilityConfig { max_abs_observation: 0.0, ..Default::default() }, "max_abs_observation"),
            (
                PlausibilityConfig { max_abs_observation: f32::NAN, ..Default::default() },
                "max_abs_observation",
            ),
            (PlausibilityConfig { action_tolerance: -1.0, ..Default::default() }, "action_tolerance"),
            (
                PlausibilityConfig { reward_tolerance: f32::INFINITY, ..Default::default() },
                "reward_tolerance",
            ),
            (PlausibilityConfig { max_version_jump: 0, ..Default::default() }, "max_version_jump"),
        ] {
            assert!(bad.validate().unwrap_err().contains(name), "{bad:?}");
        }
    }
}
