//! cemd actor: rapier3d environments and the rollout loop.
//!
//! - [`env`]: the `Env` interface; [`envs`]: the task registry; [`physics`]: the shared rapier world.
//! - [`rollout`]: K environments, action selection, the episode adder; [`evaluate`]: deterministic
//!   episodes and demonstration recording.
//! - [`service`]: `cemd-actor run` on the Zenoh fabric.
//! - [`bench`], [`render`]: the `bench` and `render` commands.

pub mod bench;
pub mod env;
pub mod envs;
pub mod evaluate;
pub mod physics;
pub mod render;
pub mod rollout;
pub mod service;
