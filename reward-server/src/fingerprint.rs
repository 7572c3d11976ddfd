//! The expert-set fingerprint ([`ExpertFingerprint`]) of a reward server's or a learner's settings:
//! computed here only, so that the two sides cannot disagree on what it covers.

use std::path::Path;

use cemd_proto::expert_fingerprint::ExpertFingerprint;
use sha2::{Digest, Sha256};

use crate::{ExpertConfig, RewardConfig, RewardError};

/// Why a fingerprint could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum FingerprintError {
    #[error("reading the demonstrations {path} to fingerprint them: {source}")]
    Read { path: String, source: std::io::Error },
    #[error(transparent)]
    Reward(#[from] RewardError),
}

/// The fingerprint of the expert set built from `demos_bytes` (the demonstrations file's contents)
/// with `expert` and `seed` (the episode shuffle and offsets), rewarded with `reward` (its T set).
pub fn fingerprint(
    demos_bytes: &[u8],
    expert: &ExpertConfig,
    reward: &RewardConfig,
    seed: u64,
) -> Result<ExpertFingerprint, RewardError> {
    let digest = Sha256::digest(demos_bytes);
    Ok(ExpertFingerprint {
        demos_sha256: digest.iter().map(|b| format!("{b:02x}")).collect(),
        demos_count: expert.demos_count.map(|n| n as u64),
        subsample: expert.subsample as u64,
        offsets_seed: seed,
        state_only: expert.state_only,
        standardize: expert.standardize,
        min_std: expert.min_std,
        alpha: reward.alpha,
        beta: reward.beta,
        horizon: reward.horizon()? as u64,
        mass_epsilon: reward.mass_epsilon,
    })
}

/// [`fingerprint`] of the demonstrations file at `path`.
pub fn fingerprint_file(
    path: &Path,
    expert: &ExpertConfig,
    reward: &RewardConfig,
    seed: u64,
) -> Result<ExpertFingerprint, FingerprintError> {
    let bytes = std::fs::read(path)
        .map_err(|source| FingerprintError::Read { path: path.display().to_string(), source })?;
    Ok(fingerprint(&bytes, expert, reward, seed)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reward() -> RewardConfig {
        RewardConfig::default().with_task_horizon(250)
    }

    #[test]
    fn the_digest_is_the_sha256_of_the_bytes() {
        // FIPS 180-2's "abc" test vector.
        let f = fingerprint(b"abc", &ExpertConfig::default(), &reward(), 0).unwrap();
        assert_eq!(f.demos_sha256, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
        assert_eq!(f.validate(), Ok(()));
    }

    #[test]
    fn it_covers_every_setting_of_the_expert_set_and_the_reward() {
        let expert = ExpertConfig::default();
        let base = fingerprint(b"demos", &expert, &reward(), 3).unwrap();
        assert_eq!(
            (base.subsample, base.offsets_seed, base.horizon, base.standardize, base.state_only),
            (20, 3, 250, true, false)
        );
        let t_1000 = RewardConfig { horizon: Some(1000), ..RewardConfig::default() };
        let beta_20 = RewardConfig { beta: 20.0, ..reward() };
        let state_only = ExpertConfig { state_only: true, ..expert.clone() };
        let unstandardized = ExpertConfig { standardize: false, subsample: 1, ..expert.clone() };
        let variants = [
            (fingerprint(b"demoz", &expert, &reward(), 3).unwrap(), vec!["demonstrations file"]),
            (fingerprint(b"demos", &expert, &t_1000, 3).unwrap(), vec!["T"]),
            (fingerprint(b"demos", &expert, &beta_20, 3).unwrap(), vec!["beta"]),
            (fingerprint(b"demos", &state_only, &reward(), 4).unwrap(), vec!["offsets seed", "state-only"]),
            (fingerprint(b"demos", &unstandardized, &reward(), 3).unwrap(), vec!["subsample", "standardize"]),
            (fingerprint(b"demos", &expert, &reward(), 3).unwrap(), vec![]),
        ];
        for (f, expected) in variants {
            assert_eq!(f.differences(&base), expected, "{f}");
        }
    }

    #[test]
    fn an_unset_horizon_or_a_missing_file_is_refused() {
        let unset = RewardConfig::default();
        assert!(fingerprint(b"x", &ExpertConfig::default(), &unset, 0).is_err());
        let err = fingerprint_file(Path::new("/no/such/demos.npz"), &ExpertConfig::default(), &reward(), 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("/no/such/demos.npz"), "{err}");
    }
}
