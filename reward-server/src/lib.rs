//! cemd reward server: the EMD math of the paper (sections 2.2 and 3.1) and PWIL's rewarder.
//!
//! - [`expert`]: demonstrations -> standardised expert atoms (subsampling, selection, scaling).
//! - [`reward`]: the reward configuration and the mapping `r = alpha * exp(-sigma * e)`.
//! - [`greedy`]: per-episode greedy coupling (paper eq. 3) and its lower bound (eq. 6), one stream each.
//! - [`exact`]: exact optimal transport between uniform masses (the paper's "true EMD", Table 2).
//! - [`fingerprint`]: the expert-set fingerprint every rewarded batch carries (file hash, settings).
//! - [`scale`]: the per-step rewards' mean and quantiles, to see a vanished EMD reward.
//! - [`score`]: the offline `score` command's computation.
//! - [`streams`]: per-(actor, episode) stream bookkeeping: in-order batches or the episode is dropped.
//! - [`service`]: `cemd-reward-server run`, the rewarder on the Zenoh fabric.

pub mod exact;
pub mod expert;
pub mod fingerprint;
pub mod greedy;
pub mod reward;
pub mod scale;
pub mod score;
pub mod score_query;
pub mod service;
pub mod streams;

pub use exact::{exact_emd, exact_transport, EmdError, Transport};
pub use expert::{ExpertConfig, ExpertSet};
pub use greedy::{StepReward, StreamRewarder};
pub use reward::{RewardConfig, UpperBound};
pub use scale::{RewardScale, ScaleSummary};
pub use score::{score, score_with, ScoreConfig, ScoreReport};

/// Errors of the reward computations.
#[derive(Debug, thiserror::Error)]
pub enum RewardError {
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("{what} has length {got}, expected {expected}")]
    Dimension { what: &'static str, expected: usize, got: usize },
    #[error("non-finite input: {0}")]
    NonFinite(String),
    #[error(transparent)]
    Emd(#[from] EmdError),
}
