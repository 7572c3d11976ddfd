//! cemd actor: rapier3d environments and the rollout loop.

pub mod env;
pub mod envs;
pub mod evaluate;
pub mod bench;
pub mod physics;
pub mod render;
pub mod rollout;
#[cfg(feature = "service")]
pub mod service;
