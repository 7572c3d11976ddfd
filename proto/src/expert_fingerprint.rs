//! The expert-set fingerprint: every setting that decides which expert atoms rewards are measured
//! against and how a transport cost becomes a reward. The reward server puts its own on every
//! rewarded batch and on its metrics; a learner whose own expert set (for its BC error and
//! evaluation EMD) was built otherwise refuses those batches, naming both settings.
//! `cemd_reward_server::fingerprint` computes it, in one place for both.

use serde::{Deserialize, Serialize};

use crate::wire::DecodeError;

/// What makes two expert sets and reward mappings the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExpertFingerprint {
    /// SHA-256 of the demonstrations file's bytes, 64 lowercase hex digits (what `sha256sum` prints).
    pub demos_sha256: String,
    /// Demonstration episodes used (a seeded shuffle picks them); `None`: all.
    pub demos_count: Option<u64>,
    /// Every `subsample`-th demonstration step is an atom.
    pub subsample: u64,
    /// Seed of the episode shuffle and of the subsampling offsets.
    pub offsets_seed: u64,
    pub state_only: bool,
    pub standardize: bool,
    /// A dimension whose expert std is at most this is not standardised (scale 1).
    pub min_std: f64,
    pub alpha: f64,
    pub beta: f64,
    /// The horizon T (agent atom mass `1/T - mass_epsilon`, `sigma = beta T / sqrt(D)`).
    pub horizon: u64,
    pub mass_epsilon: f64,
}

/// A rewarded batch whose expert set is not the learner's.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("rewarded against another expert set (differs in {}): reward server: {theirs}; learner: {ours}", .differences.join(", "))]
pub struct ExpertSetMismatch {
    pub differences: Vec<&'static str>,
    /// Boxed: the error stays small on the intake's path.
    pub theirs: Box<ExpertFingerprint>,
    pub ours: Box<ExpertFingerprint>,
}

impl ExpertFingerprint {
    /// Refuses what no reward server sends: a digest that is not 64 hex digits, a zero subsample
    /// or horizon, non-finite constants.
    pub fn validate(&self) -> Result<(), DecodeError> {
        let invalid = |field, reason: String| Err(DecodeError::Invalid { field, reason });
        let digest = &self.demos_sha256;
        if digest.len() != 64 || !digest.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
            return invalid("expert.demos_sha256", format!("`{digest}` is not 64 lowercase hex digits"));
        }
        if self.subsample == 0 || self.horizon == 0 || self.demos_count == Some(0) {
            return invalid(
                "expert",
                format!(
                    "subsample {}, horizon {} and demos_count {:?} must be at least 1",
                    self.subsample, self.horizon, self.demos_count
                ),
            );
        }
        for (field, v) in [
            ("expert.min_std", self.min_std),
            ("expert.alpha", self.alpha),
            ("expert.beta", self.beta),
            ("expert.mass_epsilon", self.mass_epsilon),
        ] {
            if !v.is_finite() {
                return invalid(field, format!("{v} is not finite"));
            }
        }
        if self.min_std < 0.0 {
            return invalid("expert.min_std", format!("{} is negative", self.min_std));
        }
        Ok(())
    }

    /// The settings in which `self` and `other` differ, by name.
    pub fn differences(&self, other: &Self) -> Vec<&'static str> {
        let same = [
            ("demonstrations file", self.demos_sha256 == other.demos_sha256),
            ("episodes", self.demos_count == other.demos_count),
            ("subsample", self.subsample == other.subsample),
            ("offsets seed", self.offsets_seed == other.offsets_seed),
            ("state-only", self.state_only == other.state_only),
            ("standardize", self.standardize == other.standardize),
            ("min std", self.min_std == other.min_std),
            ("alpha", self.alpha == other.alpha),
            ("beta", self.beta == other.beta),
            ("T", self.horizon == other.horizon),
            ("mass epsilon", self.mass_epsilon == other.mass_epsilon),
        ];
        same.into_iter().filter(|(_, same)| !same).map(|(name, _)| name).collect()
    }

    /// Ok when a batch rewarded under `self` (the reward server's) fits `ours` (the learner's).
    pub fn expect_same(&self, ours: &Self) -> Result<(), ExpertSetMismatch> {
        let differences = self.differences(ours);
        if differences.is_empty() {
            return Ok(());
        }
        Err(ExpertSetMismatch { differences, theirs: Box::new(self.clone()), ours: Box::new(ours.clone()) })
    }
}

impl std::fmt::Display for ExpertFingerprint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let episodes = self.demos_count.map_or_else(|| "all".to_string(), |n| n.to_string());
        write!(
            f,
            "demos sha256 {}, episodes {episodes}, subsample {}, offsets seed {}, state-only {}, \
             standardize {}, min std {}, alpha {}, beta {}, T {}, mass epsilon {}",
            self.demos_sha256.get(..16).unwrap_or(&self.demos_sha256),
            self.subsample,
            self.offsets_seed,
            self.state_only,
            self.standardize,
            self.min_std,
            self.alpha,
            self.beta,
            self.horizon,
            self.mass_epsilon
        )
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn fingerprint() -> ExpertFingerprint {
        ExpertFingerprint {
            demos_sha256: "0123456789abcdef".repeat(4),
            demos_count: None,
            subsample: 20,
            offsets_seed: 0,
            state_only: false,
            standardize: true,
            min_std: 0.0,
            alpha: 5.0,
            beta: 5.0,
            horizon: 1000,
            mass_epsilon: 1e-6,
        }
    }

    #[test]
    fn a_mismatch_names_what_differs_and_both_settings() {
        let ours = fingerprint();
        assert_eq!(ours.expect_same(&ours.clone()), Ok(()));
        let theirs = ExpertFingerprint { subsample: 10, horizon: 250, ..ours.clone() };
        let err = theirs.expect_same(&ours).unwrap_err();
        assert_eq!(err.differences, vec!["subsample", "T"]);
        let text = err.to_string();
        assert!(text.contains("differs in subsample, T"), "{text}");
        assert!(
            text.contains("reward server: demos sha256 0123456789abcdef, episodes all, subsample 10,"),
            "{text}"
        );
        assert!(text.contains("T 250, mass epsilon 0.000001; learner: demos sha256"), "{text}");
        assert!(
            text.contains("subsample 20, offsets seed 0, state-only false, standardize true, min std 0"),
            "{text}"
        );
        assert!(text.ends_with("T 1000, mass epsilon 0.000001"), "{text}");
    }

    #[test]
    fn every_setting_counts() {
        let ours = fingerprint();
        let changed = [
            ExpertFingerprint { demos_sha256: "f".repeat(64), ..ours.clone() },
            ExpertFingerprint { demos_count: Some(3), ..ours.clone() },
            ExpertFingerprint { offsets_seed: 1, ..ours.clone() },
            ExpertFingerprint { state_only: true, ..ours.clone() },
            ExpertFingerprint { standardize: false, ..ours.clone() },
            ExpertFingerprint { min_std: 1e-3, ..ours.clone() },
            ExpertFingerprint { alpha: 4.0, ..ours.clone() },
            ExpertFingerprint { beta: 20.0, ..ours.clone() },
            ExpertFingerprint { mass_epsilon: 0.0, ..ours.clone() },
        ];
        for c in changed {
            assert_eq!(c.differences(&ours).len(), 1, "{c}");
        }
    }

    #[test]
    fn implausible_fingerprints_are_refused() {
        assert_eq!(fingerprint().validate(), Ok(()));
        for bad in [
            ExpertFingerprint { demos_sha256: "ABCDEF".repeat(10) + "0000", ..fingerprint() },
            ExpertFingerprint { demos_sha256: "0".repeat(63), ..fingerprint() },
            ExpertFingerprint { subsample: 0, ..fingerprint() },
            ExpertFingerprint { horizon: 0, ..fingerprint() },
            ExpertFingerprint { demos_count: Some(0), ..fingerprint() },
            ExpertFingerprint { beta: f64::NAN, ..fingerprint() },
        ] {
            assert!(matches!(bad.validate(), Err(DecodeError::Invalid { .. })), "{bad:?}");
        }
    }
}
