//! cemd learner core: replay, TD3 with the CEMD loss terms on candle, policy export, checkpoints.
//!
//! - [`config`]: every hyperparameter ([`LearnerConfig`]) and the loss variants.
//! - [`replay`]: the struct-of-arrays ring buffer with per-episode links and n-step targets.
//! - [`loss`]: the CEMD critic loss (`L_g + lambda_ub L_gUB + lambda_lb L_LB`) and its gradient.
//! - [`mlp`]: the actor / twin-critic MLPs with hand-written forward and backward passes.
//! - [`kernels`]: fused CPU kernels (bias + activation, in-place Adam and Polyak updates).
//! - [`matmul`]: the AVX-512 batched matmul the passes run on (candle's matmul elsewhere).
//! - [`learner`]: [`Learner`], one TD3 update at a time.
//! - [`metrics`]: per-window averages ([`UpdateMetrics`]).
//! - [`checkpoint`]: the learner's save / load; [`resume`]: a whole service run's (replay and
//!   progress too), written so that a kill at any moment leaves a usable checkpoint.
//! - [`allocator`]: malloc tuning for the update's temporaries.
//! - [`bench`]: the `cemd-learner bench` speed measurement.
//!
//! The networked learner (`cemd-learner run`): [`service`] (the loop), [`rate_limiter`],
//! [`evaluation`], [`run_dir`] with [`tensorboard`] and [`plots`].

pub mod allocator;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod evaluation;
pub mod kernels;
pub mod learner;
pub mod loss;
pub mod matmul;
pub mod metrics;
pub mod mlp;
pub mod plots;
pub mod rate_limiter;
pub mod replay;
pub mod resume;
pub mod run_dir;
pub mod service;
pub mod tensorboard;

pub use config::{LearnerConfig, LossWeights, RewardSource, Variant};
pub use learner::Learner;
pub use metrics::UpdateMetrics;
pub use replay::{ReplayBuffer, ReplayError, Transition};

/// Everything the learner can refuse or fail at.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(transparent)]
    Policy(#[from] cemd_proto::policy::PolicyError),
    #[error("tensor computation failed: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("shape mismatch: {0}")]
    Shape(String),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}
