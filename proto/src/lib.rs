//! The cemd wire contract: everything two cemd processes (or a process and a file) must agree on.
//!
//! - [`wire`]: the versioned envelope and its typed decode errors.
//! - [`messages`]: transition, rewarded and policy messages, rate-limiter pace, JSON metrics.
//! - [`keys`]: every Zenoh key expression.
//! - [`demos`]: the demonstrations file format (NPZ).
//! - [`policy`]: the policy network's shape, its safetensors encoding and its forward pass.
//! - [`config_file`]: reading component config files (TOML).
//! - [`durable`]: files written atomically and durably (checkpoints, results).

pub mod config_file;
pub mod demos;
pub mod durable;
pub mod keys;
pub mod messages;
pub mod policy;
pub mod wire;
