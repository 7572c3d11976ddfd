//! cemd learner core: replay, TD3 with the CEMD loss terms on candle, policy export, checkpoints.
//!
//! - [`config`]: every hyperparameter ([`LearnerConfig`]) and the loss variants.
//! - [`replay`]: the struct-of-arrays ring buffer with per-episode links and n-step targets.
//! - [`methods`]: the baselines (BC, SQIL, AdRIL): how each draws its minibatches and rewards.
//! - [`loss`]: the CEMD critic loss (`L_g + lambda_ub L_gUB + lambda_lb L_LB`) and its gradient.
//! - [`mlp`]: the actor / twin-critic MLPs with hand-written forward and backward passes.
//! - [`kernels`]: fused CPU kernels (bias + activation, in-place Adam and Polyak updates).
//! - [`matmul`]: the AVX-512 batched matmul the passes run on (candle's matmul elsewhere).
//! - [`learner`]: [`Learner`], one TD3 (or SAC) update at a time.
//! - [`sac`]: soft actor-critic, the second RL base: the tanh-Gaussian actor and the temperature.
//! - [`guard`]: the check that keeps a non-finite or exploding step off the weights.
//! - [`metrics`]: per-window averages ([`UpdateMetrics`]).
//! - [`checkpoint`]: the learner's save / load; [`resume`]: a whole service run's (replay and
//!   progress too), written so that a kill at any moment leaves a usable checkpoint.
//! - [`allocator`]: malloc tuning for the update's temporaries.
//! - [`bench`]: the `cemd-learner bench` speed measurement.
//!
//! The networked learner (`cemd-learner run`): [`service`] (the loop), [`rate_limiter`] with the
//! per-task [`start_steps`], [`evaluation`], [`run_dir`] with [`tensorboard`] and [`plots`].

pub mod allocator;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod data_wait;
pub mod denormals;
pub mod evaluation;
pub mod guard;
pub mod kernels;
pub mod learner;
pub mod loss;
pub mod matmul;
pub mod methods;
pub mod metrics;
pub mod mlp;
pub mod plots;
pub mod rate_limiter;
pub mod replay;
pub mod resume;
pub mod run_dir;
pub mod sac;
pub mod service;
pub mod start_steps;
pub mod tensorboard;

pub use config::{Algo, LearnerConfig, LossWeights, RewardSource, Variant};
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
    #[error("{0}")]
    Method(String),
    #[error("shape mismatch: {0}")]
    Shape(String),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error(
        "{count} updates in a row were skipped, the last because {last}: the weights cannot move (the last checkpoint holds the last good ones)"
    )]
    Diverged { count: u64, last: guard::Blowup },
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}
