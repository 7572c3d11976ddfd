//! The cemd wire contract: everything two cemd processes (or a process and a file) must agree on.
//!
//! - [`wire`]: the versioned envelope and its typed decode errors.
//! - [`messages`]: transition, rewarded and policy messages, rate-limiter pace, JSON metrics.
//! - [`expert_fingerprint`]: the settings of a reward server's expert set, carried on its rewards.
//! - [`plausible`]: values a message can carry but no real producer makes (refused after decoding).
//! - [`keys`]: every Zenoh key expression.
//! - [`demos`]: the demonstrations file format (NPZ).
//! - [`policy`]: the policy network's shape, its safetensors encoding and its forward pass.
//! - [`tanh_gaussian`]: the tanh-Gaussian action head of a SAC policy (sampling, log density).
//! - [`action_bounds`]: a task's per-dimension action box, where the policy's output is mapped.
//! - [`config_file`]: reading component config files (TOML).
//! - [`durable`]: files written atomically and durably (checkpoints, results).
//! - [`fuzzing`]: each decoder as a receiver uses it, for the fuzz targets and garbage tests.

pub mod action_bounds;
pub mod config_file;
pub mod demos;
pub mod durable;
pub mod expert_fingerprint;
pub mod fuzzing;
pub mod keys;
pub mod messages;
pub mod plausible;
pub mod policy;
pub mod tanh_gaussian;
pub mod wire;
